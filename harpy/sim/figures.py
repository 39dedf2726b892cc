"""The paper's figures from a walk's trajectory and summary (PNG), each with a one-line
caption in ``figures.md`` beside them.

Time plots mark the walk (``harpy.sim.timeline``): DS phases shaded, the step numbers
above the axes, the push and the fall. Forces and friction are shown over the whole walk,
SS and DS, and over the DS phases stitched together (10 ms each, invisible at the scale
of the walk) with their boundaries and steps. Every limit line is labelled; a limit far
outside the data is left off the scale, and its label says so. Legends sit beside the
axes, never on the data.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.transforms import blended_transform_factory

from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, COORDINATE_NAMES
from harpy.errors import InputError
from harpy.sim.records import PHASE_DS, PHASE_SS, VlipLog
from harpy.sim.timeline import Timeline, runs

# The legs in the replay's colours (the URDF's: left blue, right orange).
LEG_COLOURS = {"left": "tab:blue", "right": "tab:orange"}
DS_COLOUR, PUSH_COLOUR, LIMIT_COLOUR = "tab:red", "goldenrod", "0.35"
MAX_STEP_LABELS = 30   # more steps than this: no step numbers above the axes
# The controllers' labels of the legs (R_s^d relabels them at every impact): the stance
# leg is "right" in every step.
CANONICAL_LEG = {"left": "swing", "right": "stance"}
CAPTIONS_FILE = "figures.md"
PNG_COMPRESS_LEVEL = 1  # zlib's fastest: files a little larger than at its default, written sooner

# Margins around the axes (inches): fixed, since measuring every label to fit them
# (``tight_layout``) took half the drawing time. Legends take the right margin.
MARGINS = {"left": 0.85, "right": 0.25, "legend": 2.7, "bottom": 0.55, "top": 0.4,
           "between": 0.95, "suptitle": 0.3}


def _save(figure, out: Path, name: str, legend: bool = True) -> Path:
    path = out / f"{name}.png"
    width, height = figure.get_size_inches()
    top = MARGINS["top"] + (MARGINS["suptitle"] if figure.get_suptitle() else 0.0)
    right = MARGINS["right"] + (MARGINS["legend"] if legend else 0.0)
    figure.subplots_adjust(
        left=MARGINS["left"] / width, right=1 - right / width,
        bottom=MARGINS["bottom"] / height, top=1 - top / height,
        wspace=MARGINS["between"] / (width / 2), hspace=MARGINS["between"] / (height / 2))
    figure.savefig(path, dpi=110, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return path


def warm_up() -> None:
    """Draw a small figure with what the walk's figures use (fonts, mathtext, a legend, the
    PNG writer) to nothing: the figures' process does it while the walk runs, so that the
    first figure does not pay for loading them."""
    figure, axis = _subplots(figsize=(2, 1))
    axis.plot([0, 1], [0, 1], label=r"$\dot\theta$")
    _legend(axis)
    axis.set_title("x")
    figure.savefig(io.BytesIO(), format="png", dpi=20)


def _subplots(*grid, figsize, **options):
    """A figure and its axes without pyplot, whose backend is the importer's to choose
    (a notebook's inline plots stay inline)."""
    figure = Figure(figsize=figsize)
    return figure, figure.subplots(*grid, **options)


def _finish(axis, xlabel: str, ylabel: str, title: str, **title_options) -> None:
    """A one-axis figure's labels, title, grid and legend."""
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.set_title(title, **title_options)
    axis.grid(alpha=0.3)
    _legend(axis)


def _legend(axis, **options) -> None:
    """The axis's legend beside it, at its top right."""
    axis.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0.0,
                **options)


def _limit_lines(axis, data: np.ndarray, limits, label: str, ls: str = "--") -> list:
    """Lines at ``limits`` labelled ``label``; returns the limits left off the scale. A
    limit more than the data's span away from it would flatten the data: it stays off the
    scale, and the label says so."""
    finite = np.asarray(data, dtype=float)
    finite = finite[np.isfinite(finite)]
    low, high = (finite.min(), finite.max()) if len(finite) else (0.0, 1.0)
    span = max(high - low, 1e-9)
    off = [value for value in limits if not low - span <= value <= high + span]
    if off:
        label += (" (off scale)" if len(off) == len(limits)
                  else f" ({', '.join(f'{value:g}' for value in off)} off scale)")
    shown = [value for value in limits if value not in off]
    for k, value in enumerate(shown):
        axis.axhline(value, color=LIMIT_COLOUR, ls=ls, lw=0.9, label=label if k == 0 else None)
    if not shown:
        axis.plot([], [], color=LIMIT_COLOUR, ls=ls, lw=0.9, label=label)
    return off


def _number_steps(axis, starts, ends, steps) -> None:
    """The step numbers above the axes, each over its span (x from ``starts`` to ``ends``)."""
    if len(steps) > MAX_STEP_LABELS:
        return
    top = blended_transform_factory(axis.transData, axis.transAxes)
    for k, (start, end, step) in enumerate(zip(starts, ends, steps, strict=True)):
        axis.text(0.5 * (start + end), 1.01, f"step {step}" if k == 0 else str(step),
                  transform=top, ha="center", va="bottom", fontsize=7, color="0.35")


def _mark_walk(axis, timeline: Timeline, fall_cause: str | None, steps: bool = True) -> None:
    """DS phases shaded, the push and the fall; with ``steps``, the step numbers above."""
    for k, (start, end) in enumerate(timeline.ds):
        axis.axvspan(start, end, color=DS_COLOUR, alpha=0.25, lw=0,
                     label=f"DS ({(end - start) * 1e3:.3g} ms, ends its step)" if k == 0
                     else None)
    if steps:
        starts = [start for _, start in timeline.step_starts]
        _number_steps(axis, starts, [*starts[1:], timeline.end],
                      [index for index, _ in timeline.step_starts])
    push = timeline.push
    if push is not None and push.instant:
        axis.axvline(push.start, color=PUSH_COLOUR, lw=2, label=push.label)
    elif push is not None:
        axis.axvspan(push.start, push.end, color=PUSH_COLOUR, alpha=0.35, lw=0,
                     label=push.label)
    if timeline.fall is not None:
        axis.axvline(timeline.fall.t, color="black", ls="--", lw=1.2,
                     label=f"fall in step {timeline.fall.step} ({fall_cause})")


class _Stitched:
    """The DS samples on one axis (ms of DS since the first impact), with the boundaries
    between the phases and the step of each."""

    def __init__(self, trajectory, timeline: Timeline):
        self.mask = trajectory["phase"] == PHASE_DS
        self.ms = np.arange(int(self.mask.sum())) * timeline.period * 1e3
        steps = trajectory["step"][self.mask]
        self.starts = np.flatnonzero(np.diff(steps, prepend=-1) != 0)
        self.steps = steps[self.starts]

    def mark(self, axis) -> None:
        starts = self.ms[self.starts]
        for k, start in enumerate(starts[1:]):
            axis.axvline(start, color="0.5", lw=0.8, ls=":",
                         label="between two DS phases" if k == 0 else None)
        _number_steps(axis, starts, np.append(starts[1:], self.ms[-1:]), self.steps)


def _ratio(tangential, normal):
    """|lambda_T / lambda_N| where the foot carries a load; a gap where it is in the air."""
    return np.divide(np.abs(tangential), normal, out=np.full(len(normal), np.nan),
                     where=normal > 0)


def _joint_figure(t, series, timeline, fall_cause, events, rows, unit: str, title: str):
    """One row per group of joints (``rows``: (name, joints, limits, limit label)), the
    walk's steps numbered above the first."""
    figure, axes = _subplots(len(rows), 1, figsize=(10, 6.5), sharex=True)
    for row, (axis, (name, joints, limits, limit_label)) in enumerate(zip(axes, rows,
                                                                          strict=True)):
        for joint in joints:
            index = COORDINATE_NAMES.index(joint)
            colour = next((LEG_COLOURS[leg] for leg in LEG_COLOURS if joint.startswith(leg)),
                          "black")
            axis.plot(t, series[:, index], color=colour, lw=1, label=joint)
        _limit_lines(axis, series[:, [COORDINATE_NAMES.index(j) for j in joints]], limits,
                     limit_label)
        marked = [event for event in events if event["joint"] in joints]
        if marked:
            axis.plot([e["t"] for e in marked], [e["value"] for e in marked], "kx", ms=8,
                      mew=2, label="at its stop")
        _mark_walk(axis, timeline, fall_cause, steps=row == 0)
        axis.set_ylabel(f"{name} ({unit})")
        axis.grid(alpha=0.3)
        _legend(axis)
    axes[-1].set_xlabel("time (s)")
    figure.suptitle(title)
    return figure


def _contact_figure(t, forces, stitched, timeline, fall_cause, quantity, limits, ylabel,
                    title):
    """Both feet over the whole walk (top) and over the DS phases stitched (bottom)."""
    figure, (whole, ds) = _subplots(2, 1, figsize=(10, 7))
    values = {leg: quantity(forces[:, 2 * k], forces[:, 2 * k + 1])
              for k, leg in enumerate(LEG_COLOURS)}
    for leg, series in values.items():
        whole.plot(t, series, color=LEG_COLOURS[leg], lw=1, label=f"{leg} foot")
        ds.plot(stitched.ms, series[stitched.mask], color=LEG_COLOURS[leg], lw=1,
                marker=".", ms=3, label=f"{leg} foot")
    for axis, mask in ((whole, slice(None)), (ds, stitched.mask)):
        data = np.concatenate([series[mask] for series in values.values()])
        for value, label, ls in limits:
            _limit_lines(axis, data, [value], label, ls)
        axis.set_ylabel(ylabel)
        axis.grid(alpha=0.3)
    _mark_walk(whole, timeline, fall_cause)
    stitched.mark(ds)
    whole.set_xlabel("time (s): SS and DS (shaded)")
    ds.set_xlabel("DS phases stitched together (ms)")
    for axis in (whole, ds):
        _legend(axis)
    figure.suptitle(title)
    return figure


_HIPS, _KNEES = ("left_hip", "right_hip"), ("left_knee", "right_knee")


class _Walk:
    """What the figures of one walk read, derived once."""

    def __init__(self, trajectory: dict[str, np.ndarray], summary: dict, limits):
        self.trajectory, self.summary, self.limits = trajectory, summary, limits
        self.t, self.q, self.v = trajectory["t"], trajectory["q"], trajectory["v"]
        self.timeline = Timeline.of(trajectory, summary)
        self.cause = summary["fall_cause"]
        self.stitched = _Stitched(trajectory, self.timeline)


def _joint_angles(walk: _Walk):
    limits = walk.limits
    events = [event for step in walk.summary["steps"] for event in step["joint_limit_events"]]
    return _joint_figure(walk.t, walk.q, walk.timeline, walk.cause, events, (
        ("torso pitch, hip angles", ("torso_pitch", *_HIPS), (limits.hip_min, limits.hip_max),
         f"hip range {limits.hip_min:g} to {limits.hip_max:g} rad"),
        ("knee angles", _KNEES, (limits.knee_min, limits.knee_max),
         f"knee range {limits.knee_min:g} to {limits.knee_max:g} rad")),
        "rad", "Joint angles: torso pitch (absolute), hips (to the torso), knees (to the femur)")


def _joint_velocities(walk: _Walk):
    rate = walk.limits.joint_velocity_limit
    return _joint_figure(walk.t, walk.v, walk.timeline, walk.cause, [], (
        ("torso pitch rate, hip velocities", ("torso_pitch", *_HIPS), (-rate, rate),
         f"joint rate limit ±{rate:g} rad/s"),
        ("knee velocities", _KNEES, (-rate, rate), f"joint rate limit ±{rate:g} rad/s")),
        "rad/s", "Joint velocities")


def _phase_portrait(walk: _Walk):
    """theta = hip x - stance foot x (the stance foot is where the foot of the stance leg is
    at that sample), SS black, DS red, impacts green."""
    trajectory, timeline, t = walk.trajectory, walk.timeline, walk.t
    hip = COORDINATE_NAMES.index("hip_x")
    theta, dtheta = walk.q[:, hip] - trajectory["stance_foot_x"], walk.v[:, hip]
    figure, axis = _subplots(figsize=(8.5, 5))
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
    if timeline.push is not None:
        at = int(np.searchsorted(t, timeline.push.start))
        axis.plot(theta[at], dtheta[at], "*", color=PUSH_COLOUR, ms=14, mec="black",
                  label=timeline.push.label)
    if timeline.fall is not None:
        axis.plot(theta[-1], dtheta[-1], "kX", ms=10, label=f"fall ({walk.cause})")
    _finish(axis, r"$\theta$: hip x relative to the stance foot (m)",
            r"$\dot\theta$: hip x velocity (m/s)", "Phase portrait of the zero-dynamics states")
    return figure


def _friction_ratio(walk: _Walk):
    limits = walk.limits
    cones = [(limits.mu_s, f"mu_s = {limits.mu_s:g} (static friction)", "--")]
    if walk.summary["mu_k"] is not None:  # null on a plant with one coefficient (MuJoCo)
        cones.append((limits.mu_k, f"mu_k = {limits.mu_k:g} (kinetic friction)", ":"))
    return _contact_figure(
        walk.t, walk.trajectory["forces"], walk.stitched, walk.timeline, walk.cause, _ratio,
        cones, "|lambda_T / lambda_N|",
        "Friction used at each foot: tangential over normal force")


def _normal_force(walk: _Walk):
    least = walk.limits.min_normal_force
    return _contact_figure(
        walk.t, walk.trajectory["forces"], walk.stitched, walk.timeline, walk.cause,
        lambda tangential, normal: normal,
        [(least, f"{least:g} N: least load in contact", "--")],
        "lambda_N (N)", "Normal force at each foot")


def _thrust(walk: _Walk):
    limits, stitched = walk.limits, walk.stitched
    thrust = walk.trajectory["thrust"][stitched.mask]
    figure, axis = _subplots(figsize=(10, 4))
    axis.step(stitched.ms, thrust, where="post", color="tab:purple", lw=1.2,
              label="thrust F_th")
    _limit_lines(axis, thrust, (limits.thrust_min, limits.thrust_max),
                 f"thrust limits {limits.thrust_min:g} to {limits.thrust_max:g} N")
    stitched.mark(axis)
    _finish(axis, "DS phases stitched together (ms)", "thrust F_th (N)",
            "Thruster action in the DS phases (zero in SS)", pad=14)
    return figure


def _vlip_force(walk: _Walk):
    vlip = VlipLog.from_arrays(walk.trajectory)
    figure, axis = _subplots(figsize=(10, 4.5))
    axis.plot(vlip.t, vlip.standard_force, color="0.55", lw=2.4,
              label="what the standard control (w = r) asks")
    axis.plot(vlip.t, vlip.force, color="tab:blue", lw=1, label="applied")
    axis.plot(vlip.t, vlip.force_high, color=LIMIT_COLOUR, ls="--", lw=0.9,
              label="u_v bounds of the sample")
    axis.plot(vlip.t, vlip.force_low, color=LIMIT_COLOUR, ls="--", lw=0.9)
    _shade_erg(axis, vlip)
    _mark_walk(axis, walk.timeline, walk.cause)
    _finish(axis, "time (s), SS samples", "u_v (N)",
            "Control input in the VLIP model: ERG vs standard control", pad=14)
    return figure


def _mapped_torques(walk: _Walk):
    vlip = VlipLog.from_arrays(walk.trajectory)
    return _torque_grid(
        (("Upsilon(u_v)", vlip.t, vlip.mapped, "tab:blue", 1.0),
         ("applied", vlip.t, vlip.applied, "tab:red", 1.0)),
        walk.limits.torque_limit, "time (s), SS samples",
        "SS control actions: Upsilon(u_v) mapped from the VLIP model and the torques the"
        " joints apply")



class _Kind(NamedTuple):
    """A figure of the walk: how it is drawn, its caption from the summary, whether it
    needs the VLIP controller's samples, and its panels (axes), which set how long it takes
    to draw."""

    draw: Callable[[_Walk], Figure]
    caption: Callable[[dict], str]
    vlip: bool = False
    panels: int = 1


_FIGURES = {
    "joint_angles": _Kind(_joint_angles, lambda summary: (
        "Torso pitch and joint angles over the walk, with the joints' ranges (mechanical"
        " stops; a joint that met one is marked x), the DS phases, the push and the fall."),
        panels=2),
    "joint_velocities": _Kind(_joint_velocities, lambda summary: (
        "Torso pitch rate and joint velocities over the walk, with the joint rate limit"
        " (summary.json's joint_rate_events), the DS phases, the push and the fall."),
        panels=2),
    "phase_portrait": _Kind(_phase_portrait, lambda summary: (
        "Hip position relative to the stance foot against the hip velocity: SS black, DS"
        " red, the impacts green; a periodic walk traces one closed loop.")),
    "friction_ratio": _Kind(_friction_ratio, lambda summary: (
        "Friction ratio |lambda_T / lambda_N| of each foot on the ground over the whole walk"
        " (gaps: the foot in the air) and over the DS phases stitched, against mu_s"
        + (" and mu_k." if summary["mu_k"] is not None else ".")), panels=2),
    "normal_force": _Kind(_normal_force, lambda summary: (
        "Normal force of each foot over the whole walk (zero: in the air) and over the DS"
        " phases stitched, where both feet share the load with the thrust."), panels=2),
    "thrust": _Kind(_thrust, lambda summary: (
        "Thrust the DS MPC applies in each DS phase (stitched; the thruster is off in SS),"
        " with its limits.")),
    "vlip_force": _Kind(_vlip_force, lambda summary: (
        f"The VLIP leg force u_v applied in SS (ERG {'on' if summary['options']['erg'] else 'off'})"
        " over what the standard control asks (grey, under it where the ERG leaves the"
        " reference alone; shaded where it governs), inside the bounds of each sample."),
        vlip=True),
    "mapped_torques": _Kind(_mapped_torques, lambda summary: (
        "The joint torques Upsilon(u_v) that the VLIP force maps to and those applied, per"
        " joint of the stance and swing legs (the gait relabels the legs at every impact)."),
        vlip=True, panels=4),
}


def figure_names(trajectory: dict[str, np.ndarray]) -> tuple[str, ...]:
    """The walk's figures: the VLIP ones where its SS controller was the VLIP's."""
    has_vlip = len(trajectory.get("vlip_t", ())) > 0
    return tuple(name for name, kind in _FIGURES.items() if has_vlip or not kind.vlip)


def draw_figure(trajectory: dict[str, np.ndarray], summary: dict, limits, name: str) -> Figure:
    """The walk's figure ``name`` (one of ``figure_names``), to show or save as one likes;
    ``limits`` as in ``write_figures``."""
    return _FIGURES[name].draw(_Walk(trajectory, summary, limits))


def drawing_order(names: Sequence[str]) -> tuple[str, ...]:
    """``names``, those of most panels (the longest to draw) first: processes that take
    them in turn in this order end within a small figure of each other."""
    return tuple(sorted(names, key=lambda name: -_FIGURES[name].panels))


def write_figures(trajectory: dict[str, np.ndarray], summary: dict, limits, out: str | Path,
                  names: Sequence[str] | None = None, captions: bool = True) -> list[Path]:
    """The walk's figures of ``names`` (default: all of them, ``figure_names``) in ``out``
    (PNG) and, with ``captions``, the captions of all of them (``figures.md``); ``limits``
    are the plant's (``Parameters.limits``). Returns the PNG paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    every = figure_names(trajectory)
    names = every if names is None else tuple(names)
    unknown = [name for name in names if name not in every]
    if unknown:
        raise InputError(f"no figure {', '.join(unknown)} for this walk; its figures are"
                         f" {', '.join(every)}")
    walk = _Walk(trajectory, summary, limits)
    paths = [_save(_FIGURES[name].draw(walk), out, name) for name in names]
    if captions:
        _write_captions(out, {name: _FIGURES[name].caption(summary) for name in every})
    return paths


def _shade_erg(axis, vlip: VlipLog) -> None:
    """Shade the SS samples in which the ERG held w away from r."""
    for k, (first, last) in enumerate(runs(vlip.erg_active)):
        axis.axvspan(vlip.t[first], vlip.t[last], color="tab:green", alpha=0.2, lw=0,
                     label="ERG governing" if k == 0 else None)


def _torque_grid(series, torque_limit: float, xlabel: str, title: str):
    """Per joint, each of ``series`` ((label, t, (n, 4) torques, colour, width)) against
    the torque limit; a panel far below the limit says so instead of drawing it."""
    figure, axes = _subplots(2, 2, figsize=(11, 6.5), sharex=True)
    label = f"torque limit ±{torque_limit:g} N m"
    for j, (axis, name) in enumerate(zip(axes.ravel(), ACTUATED_JOINT_NAMES, strict=True)):
        for series_label, t, torques, colour, lw in series:
            axis.plot(t, torques[:, j], color=colour, lw=lw, label=series_label)
        data = np.concatenate([torques[:, j] for _, _, torques, *_ in series])
        off = _limit_lines(axis, data, (-torque_limit, torque_limit), label)
        if off:
            which = f"±{torque_limit:g}" if len(off) == 2 else f"{off[0]:g}"
            axis.text(0.98, 0.03, f"limit {which} N m off scale",
                      transform=axis.transAxes, ha="right", fontsize=7, color=LIMIT_COLOUR)
        axis.set_title(_canonical_title(name))
        axis.grid(alpha=0.3)
    for axis in axes[:, 0]:
        axis.set_ylabel("torque (N m)")
    for axis in axes[1]:
        axis.set_xlabel(xlabel)
    handles = [Line2D([], [], color=colour, lw=lw, label=series_label)
               for series_label, _, _, colour, lw in series]
    handles.append(Line2D([], [], color=LIMIT_COLOUR, ls="--", lw=0.9, label=label))
    figure.legend(handles=handles, loc="upper right", fontsize=8)
    figure.suptitle(title)
    return figure


def _canonical_title(joint: str) -> str:
    leg, part = joint.split("_")
    return f"{CANONICAL_LEG[leg]} {part} ({joint} in the gait's labels)"


def _write_captions(out: Path, captions: dict[str, str]) -> Path:
    path = out / CAPTIONS_FILE
    path.write_text("# Figures\n\n" + "".join(
        f"## {name}.png\n\n{caption}\n\n![{name}]({name}.png)\n\n"
        for name, caption in captions.items()))
    return path


def write_erg_comparison_figures(comparison, out: str | Path) -> list[Path]:
    """The paper's two ERG figures from an ``ErgComparison``: u_v under the standard control
    and the ERG with the force range, and the ERG's Upsilon(u_v) per joint (standard dashed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # The standard control's curve is wide and under the ERG's: where the ERG leaves the
    # reference alone, the two are the same and both show.
    runs = (("standard control (w = r)", comparison.standard, "0.55", 2.4),
            ("ERG", comparison.erg, "tab:blue", 1.1))
    figure, axis = _subplots(figsize=(10, 4))
    for label, run, colour, lw in runs:
        axis.plot(run.vlip.t, run.vlip.force, color=colour, lw=lw, label=label)
    forces = np.concatenate([run.vlip.force for _, run, *_ in runs])
    _limit_lines(axis, forces, comparison.force_bounds,
                 f"u_v range {comparison.force_bounds[0]:g} to"
                 f" {comparison.force_bounds[1]:g} N")
    _shade_erg(axis, comparison.erg.vlip)
    _finish(axis, "SS time (s)", "u_v (N)",
            "Control input in the VLIP model: ERG vs standard control", pad=14)
    paths = [_save(figure, out, "vlip_force_comparison")]

    figure = _torque_grid([(label, run.vlip.t, run.vlip.mapped, colour, lw)
                           for label, run, colour, lw in runs],
                          comparison.torque_limit, "SS time (s)",
                          "SS phase control actions Upsilon(u_v) mapped from the VLIP model")
    paths.append(_save(figure, out, "mapped_torques_comparison"))
    _write_captions(out, {
        "vlip_force_comparison": "The VLIP leg force u_v of the standard control (grey) and"
        " of the ERG (blue; shaded where it governs) from the same perturbed landing, with the"
        " force range the ERG keeps.",
        "mapped_torques_comparison": "The joint torques Upsilon(u_v) of the two runs, per joint"
        " of the stance and swing legs, against the torque limit (off the scale when far"
        " above them)."})
    return paths
