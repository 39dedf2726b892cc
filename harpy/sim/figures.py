"""The paper's figures from a walk's trajectory (PNG).

joint_angles, joint_velocities, phase_portrait (theta, dtheta: SS black, DS red, impact
green), friction_ratio and normal_force per leg over the DS phases stitched together,
thrust (DS phases stitched), vlip_force (ERG vs standard) and mapped_torques (Upsilon).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, COORDINATE_NAMES
from harpy.sim.records import PHASE_DS, PHASE_SS, VlipLog

LEG_COLOURS = {"left": "black", "right": "tab:red"}


# Margins around the axes (inches): fixed, since measuring every label to fit them
# (``tight_layout``) took half the drawing time.
MARGINS = {"left": 0.85, "right": 0.2, "bottom": 0.55, "top": 0.4, "between": 0.75,
           "suptitle": 0.3}


def _save(figure, out: Path, name: str) -> Path:
    path = out / f"{name}.png"
    width, height = figure.get_size_inches()
    top = MARGINS["top"] + (MARGINS["suptitle"] if figure.get_suptitle() else 0.0)
    figure.subplots_adjust(
        left=MARGINS["left"] / width, right=1 - MARGINS["right"] / width,
        bottom=MARGINS["bottom"] / height, top=1 - top / height,
        wspace=MARGINS["between"] / (width / 2), hspace=MARGINS["between"] / (height / 2))
    figure.savefig(path, dpi=110)
    return path


def _subplots(*grid, figsize, **options):
    """A figure and its axes without pyplot, whose backend is the importer's to choose
    (a notebook's inline plots stay inline)."""
    figure = Figure(figsize=figsize)
    return figure, figure.subplots(*grid, **options)


def _stitched(trajectory):
    """The DS samples only, on a stitched axis (ms of DS since the first impact)."""
    ds = trajectory["phase"] == PHASE_DS
    # DS samples are one control period apart; the gaps between phases are longer.
    gaps = np.diff(trajectory["t"][ds])
    period = float(gaps.min()) if len(gaps) else 0.0
    return ds, np.arange(int(ds.sum())) * period * 1e3


def write_figures(trajectory: dict[str, np.ndarray], out: str | Path, mu_s: float,
                  thrust_bounds: tuple[float, float], torque_limit: float) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t, q, v = trajectory["t"], trajectory["q"], trajectory["v"]
    paths = []
    joints = [COORDINATE_NAMES.index(n) for n in ("torso_pitch", *ACTUATED_JOINT_NAMES)]

    for name, data, unit in (("joint_angles", q, "rad"), ("joint_velocities", v, "rad/s")):
        figure, axis = _subplots(figsize=(8, 4.5))
        for index in joints:
            axis.plot(t, data[:, index], label=COORDINATE_NAMES[index], lw=1)
        axis.set_xlabel("time (s)")
        axis.set_ylabel(f"{name.split('_')[1][:-1]} ({unit})")
        axis.set_title(f"{'Joint angle' if name == 'joint_angles' else 'Joint velocity'}"
                       " trajectories")
        axis.legend(fontsize=8, ncol=3)
        axis.grid(alpha=0.3)
        paths.append(_save(figure, out, name))

    # Phase portrait of theta = hip x - stance foot x (the stance foot is where the
    # foot of the stance leg is at that sample), SS black, DS red, impacts green.
    hip = COORDINATE_NAMES.index("hip_x")
    theta, dtheta = q[:, hip] - trajectory["stance_foot_x"], v[:, hip]
    figure, axis = _subplots(figsize=(6, 5))
    phase = trajectory["phase"]
    for label, code, colour in (("SS", PHASE_SS, "black"), ("DS", PHASE_DS, "red")):
        mask = phase == code
        segments = np.split(np.arange(len(t)), np.where(np.diff(mask.astype(int)) != 0)[0] + 1)
        first = True
        for segment in segments:
            if mask[segment[0]]:
                axis.plot(theta[segment], dtheta[segment], color=colour, lw=1.2 if code else 0.8,
                          label=label if first else None)
                first = False
    impacts = np.where((phase[:-1] == PHASE_SS) & (phase[1:] == PHASE_DS))[0]
    for k, i in enumerate(impacts):
        axis.plot([theta[i], theta[i + 1]], [dtheta[i], dtheta[i + 1]], color="green", lw=1.5,
                  label="impact" if k == 0 else None)
    axis.set_xlabel(r"$\theta$: hip x relative to the stance foot (m)")
    axis.set_ylabel(r"$\dot\theta$ (m/s)")
    axis.set_title("Phase portrait of the zero-dynamics states")
    axis.legend()
    axis.grid(alpha=0.3)
    paths.append(_save(figure, out, "phase_portrait"))

    ds, axis_ms = _stitched(trajectory)
    forces = trajectory["forces"][ds]

    def ratio(tangential, normal):
        """|lambda_T / lambda_N| where the foot carries a load; a gap where it is in the air."""
        return np.divide(np.abs(tangential), normal, out=np.full(len(normal), np.nan),
                         where=normal > 0)

    for name, values, ylabel, limit in (
        ("friction_ratio", [ratio(forces[:, 0], forces[:, 1]), ratio(forces[:, 2], forces[:, 3])],
         "|lambda_T / lambda_N|", mu_s),
        ("normal_force", [forces[:, 1], forces[:, 3]], "lambda_N (N)", None),
    ):
        figure, axes = _subplots(1, 2, figsize=(10, 4), sharey=True)
        for axis, leg, series in zip(axes, ("left", "right"), values, strict=True):
            axis.plot(axis_ms, series, color=LEG_COLOURS[leg], lw=1)
            if limit is not None:
                axis.axhline(limit, color="gray", ls="--", lw=1, label=f"mu_s = {limit}")
                axis.legend()
            axis.set_title(f"{'Coefficient of friction' if limit else 'Normal force'}"
                           f" - {leg} leg")
            axis.set_xlabel("DS time, phases stitched (ms)")
            axis.grid(alpha=0.3)
        axes[0].set_ylabel(ylabel)
        paths.append(_save(figure, out, name))

    figure, axis = _subplots(figsize=(8, 4))
    axis.step(axis_ms, trajectory["thrust"][ds], where="post", color="tab:blue", lw=1)
    for bound in thrust_bounds:
        axis.axhline(bound, color="gray", ls="--", lw=1)
    axis.set_xlabel("DS time, phases stitched (ms)")
    axis.set_ylabel("thrust F_th (N)")
    axis.set_title("Thruster action during the DS phases (SS omitted: thrust off)")
    axis.grid(alpha=0.3)
    paths.append(_save(figure, out, "thrust"))

    if len(trajectory.get("vlip_t", ())):
        vlip = VlipLog.from_arrays(trajectory)
        figure, axis = _subplots(figsize=(8, 4))
        axis.plot(vlip.t, vlip.standard_force, color="gray",
                  lw=1, label="what the standard control (w = r) asks")
        axis.plot(vlip.t, vlip.force, color="tab:blue", lw=1,
                  label="applied (ERG on unless --no-erg)")
        axis.plot(vlip.t, vlip.force_high, "k--", lw=0.8,
                  label="limits")
        axis.plot(vlip.t, vlip.force_low, "k--", lw=0.8)
        axis.set_xlabel("time (s), SS samples")
        axis.set_ylabel("u_v (N)")
        axis.set_title("Control input in the VLIP model: ERG vs standard control")
        axis.legend(fontsize=8)
        axis.grid(alpha=0.3)
        paths.append(_save(figure, out, "vlip_force"))

        figure, axes = _subplots(2, 2, figsize=(10, 6), sharex=True)
        for j, (axis, name) in enumerate(zip(axes.ravel(), ACTUATED_JOINT_NAMES, strict=True)):
            axis.plot(vlip.t, vlip.mapped[:, j], lw=1,
                      color="tab:blue", label="Upsilon(u_v)")
            axis.plot(vlip.t, vlip.applied[:, j], lw=1,
                      color="tab:red", label="applied")
            axis.axhline(torque_limit, color="gray", ls="--", lw=0.8)
            axis.axhline(-torque_limit, color="gray", ls="--", lw=0.8)
            axis.set_title(f"{name} (canonical labels)")
            axis.set_ylabel("torque (N m)")
            axis.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        for axis in axes[1]:
            axis.set_xlabel("time (s), SS samples")
        figure.suptitle("SS control actions: Upsilon(u_v) mapped from the VLIP model and the"
                        " torques the joints apply")
        paths.append(_save(figure, out, "mapped_torques"))
    return paths


def write_erg_comparison_figures(comparison, out: str | Path) -> list[Path]:
    """The paper's two ERG figures from an ``ErgComparison``: u_v under the standard control
    and the ERG with the force range, and the ERG's Upsilon(u_v) per joint (standard dashed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = (("standard control (w = r)", comparison.standard, "gray"),
            ("ERG", comparison.erg, "tab:blue"))
    figure, axis = _subplots(figsize=(8, 4))
    for label, run, colour in runs:
        vlip = run.vlip
        axis.plot(vlip.t, vlip.force, color=colour, lw=1.2,
                  label=label)
    for bound in comparison.force_bounds:
        axis.axhline(bound, color="k", ls="--", lw=0.8)
    axis.set_xlabel("SS time (s)")
    axis.set_ylabel("u_v (N)")
    axis.set_title("Control input in the VLIP model: ERG vs standard control")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3)
    paths = [_save(figure, out, "vlip_force_comparison")]

    figure, axes = _subplots(2, 2, figsize=(10, 6), sharex=True)
    for j, (axis, name) in enumerate(zip(axes.ravel(), ACTUATED_JOINT_NAMES, strict=True)):
        for label, run, colour in runs:
            vlip = run.vlip
            axis.plot(vlip.t, vlip.mapped[:, j], color=colour,
                      lw=1, ls="--" if run is comparison.standard else "-", label=label)
        for sign in (1, -1):
            axis.axhline(sign * comparison.torque_limit, color="k", ls=":", lw=0.8)
        axis.set_title(f"Upsilon(u_v): {name} (canonical labels)")
        axis.set_ylabel("torque (N m)")
        axis.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for axis in axes[1]:
        axis.set_xlabel("SS time (s)")
    figure.suptitle("SS phase control actions mapped from the VLIP model")
    paths.append(_save(figure, out, "mapped_torques_comparison"))
    return paths
