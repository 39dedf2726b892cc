"""One campaign sample: its disturbances made into a plant and a walk, walked by every
variant, each walk reduced to a ``CampaignRow``.

The controllers always run on the nominal model (the packaged gait, default parameters);
the plant is the sample's body and floor (``plant_robot``). Every solver is built inside
the walk, in whichever process runs it, so a sample gives the same row wherever it runs.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace
from functools import cache
from pathlib import Path

import numpy as np

from harpy.campaign.spec import FIELDS, CampaignSpec, Variant
from harpy.control.gait import Gait
from harpy.control.gait_library import GaitLibrary, load_walking_gait
from harpy.dynamics.robot import Robot, robot_from_urdf_text
from harpy.dynamics.urdf import urdf_text
from harpy.params import Parameters
from harpy.sim.walk import Push, WalkOptions, WalkResult, run_walk

# A walk that raised instead of ending as a result (a bug, not a fall): its row says so.
ERROR_CAUSE = "error"


@dataclass(frozen=True)
class Outcome:
    """What one walk did (units in the names; NaN where a walk never measured it)."""

    success: bool               # walked every step without a fall
    steps_completed: int
    fell: bool
    fall_step: int              # -1 if it did not fall
    fall_cause: str             # one of hybrid.FALL_CAUSES, ERROR_CAUSE, or ""
    fall_reason: str
    max_friction_ratio: float   # largest |lambda_t| / lambda_n of a foot on the ground
    min_normal_force_n: float
    max_slip_m: float           # farthest a foot slid while on the ground
    slip_steps: int
    inadmissible_impacts: int   # touchdowns whose eq. (3) impulses the ground cannot give
    #                             (none on a plant without impacts, MuJoCo's soft contact)
    peak_thrust_n: float
    peak_torque_nm: float
    erg_active_fraction: float  # of the SS samples, over the steps begun
    mpc_fallbacks: int
    simulated_time_s: float
    wall_time_s: float          # the computer's, not the walk's: left out of comparisons

    @classmethod
    def from_summary(cls, summary: dict, steps: int) -> Outcome:
        """The outcome of a walk of ``steps`` steps from its ``summary.json``."""
        per_step = summary["steps"]

        def values(get) -> list[float]:
            return [x for x in (get(step) for step in per_step) if x is not None]

        def largest(get) -> float:
            found = values(get)
            return max(found) if found else math.nan

        fell = bool(summary["fell"])
        erg = values(lambda s: s["erg_active_fraction"])
        minimum = values(lambda s: s["min_normal_force_n"]["overall"])
        slips = [x for step in per_step for x in step["slip_m"].values() if x is not None]
        return cls(
            success=not fell and summary["steps_completed"] == steps,
            steps_completed=summary["steps_completed"], fell=fell,
            fall_step=summary["fall_step"] if summary["fall_step"] is not None else -1,
            fall_cause=summary["fall_cause"] or "", fall_reason=summary["fall_reason"] or "",
            max_friction_ratio=largest(lambda s: s["max_friction_ratio"]["overall"]),
            min_normal_force_n=min(minimum) if minimum else math.nan,
            max_slip_m=max(slips) if slips else math.nan,
            slip_steps=len(summary["slip_steps"]),
            inadmissible_impacts=len(summary["inadmissible_impact_steps"] or ()),
            peak_thrust_n=largest(lambda s: s["peak_thrust_n"]),
            peak_torque_nm=largest(lambda s: s["peak_torque_nm"]),
            erg_active_fraction=float(np.mean(erg)) if erg else math.nan,
            mpc_fallbacks=sum(step["mpc_fallbacks"] for step in per_step),
            simulated_time_s=summary["simulated_time_s"], wall_time_s=summary["wall_time_s"])

    @classmethod
    def error(cls, failure: Exception, wall: float) -> Outcome:
        nan = math.nan
        return cls(success=False, steps_completed=0, fell=True, fall_step=-1,
                   fall_cause=ERROR_CAUSE, fall_reason=f"{type(failure).__name__}: {failure}",
                   max_friction_ratio=nan, min_normal_force_n=nan, max_slip_m=nan,
                   slip_steps=0, inadmissible_impacts=0, peak_thrust_n=nan, peak_torque_nm=nan,
                   erg_active_fraction=nan, mpc_fallbacks=0, simulated_time_s=0.0,
                   wall_time_s=wall)


@dataclass(frozen=True)
class CampaignRow:
    """One sample walked by one variant: its inputs (``FIELDS`` of the spec, the floor's
    mu_k and the noise seed) and its outcome."""

    sample: int
    variant: str
    thrust: bool
    erg: bool
    inputs: dict[str, float]
    outcome: Outcome

    def flat(self) -> dict[str, object]:
        """One flat record: the table's columns (``results.COLUMNS``)."""
        return {"sample": self.sample, "variant": self.variant, "thrust": self.thrust,
                "erg": self.erg, **self.inputs, **asdict(self.outcome)}

    @classmethod
    def from_flat(cls, record: dict[str, object]) -> CampaignRow:
        outcome = Outcome(**{f.name: record[f.name] for f in fields(Outcome)})
        return cls(sample=record["sample"], variant=record["variant"],
                   thrust=record["thrust"], erg=record["erg"],
                   inputs={name: record[name] for name in INPUT_COLUMNS}, outcome=outcome)


# The inputs of a row: the drawn fields, then those derived from them.
INPUT_COLUMNS = (*FIELDS, "mu_k", "noise_seed")


@dataclass(frozen=True)
class SampleSetup:
    """Sample ``index`` of a campaign, ready to walk: the plant and the walk options of a
    variant follow from it."""

    index: int
    inputs: dict[str, float]
    steps: int

    @classmethod
    def draw(cls, spec: CampaignSpec, index: int) -> SampleSetup:
        inputs = spec.draw(index)
        inputs["push_step"] = int(inputs["push_step"])
        inputs["mu_k"] = inputs["mu_s"] * inputs["mu_k_ratio"]
        return cls(index=index, inputs={name: inputs[name] for name in INPUT_COLUMNS},
                   steps=spec.steps)

    def push(self) -> Push:
        x = self.inputs
        return Push(kind="impulse", magnitude=x["push_impulse"], angle=x["push_angle"],
                    step=x["push_step"], phase=x["push_phase"])

    def options(self, variant: Variant) -> WalkOptions:
        return variant.walk_options(steps=self.steps, push=self.push(),
                                    seed=self.inputs["noise_seed"],
                                    initial_noise=self.inputs["initial_noise"])

    def plant_robot(self, params: Parameters) -> Robot:
        """The true body and floor of this sample: ``params`` with its masses scaled by
        (1 + error), the torso COM moved, and the floor's mu_s, mu_k."""
        x, body = self.inputs, params.body
        plant = replace(
            params,
            body=replace(body, m_T=body.m_T * (1 + x["torso_mass_error"]),
                         m_h=body.m_h * (1 + x["hip_mass_error"]),
                         m_k=body.m_k * (1 + x["leg_mass_error"])),
            limits=replace(params.limits, mu_s=x["mu_s"], mu_k=x["mu_k"]))
        text = urdf_text(plant, torso_com_offset=(x["torso_com_x"], x["torso_com_z"]))
        return robot_from_urdf_text(text, plant, f"the plant of campaign sample {self.index}")

    def walk(self, variant: Variant) -> WalkResult:
        """The walk of ``variant`` on this sample (what ``harpy walk --campaign`` replays)."""
        robot = nominal_robot()
        return run_walk(robot, variant_gait(variant.gait), self.options(variant),
                        gait_source=variant.gait, plant_robot=self.plant_robot(robot.params))


@cache
def nominal_robot() -> Robot:
    """The controllers' robot, loaded once per process."""
    import harpy

    return harpy.load()


@cache
def variant_gait(gait: str) -> Gait | GaitLibrary:
    """A variant's gait or gait library (a packaged name or a file), loaded once per
    process."""
    return load_walking_gait(gait)


def run_sample(spec: CampaignSpec, index: int) -> list[CampaignRow]:
    """Sample ``index`` walked by every variant of ``spec``, in the spec's order."""
    setup = SampleSetup.draw(spec, index)
    rows = []
    for variant in spec.variants:
        started = time.perf_counter()
        try:
            outcome = Outcome.from_summary(setup.walk(variant).summary, spec.steps)
        except Exception as failure:  # a bug in one walk must not end the campaign
            outcome = Outcome.error(failure, time.perf_counter() - started)
        rows.append(CampaignRow(index, variant.name, variant.thrust, variant.erg,
                                dict(setup.inputs), outcome))
    return rows


@dataclass(frozen=True)
class ChunkResult:
    """Samples walked one after the other in one worker: each sample's rows, in order, the
    seconds the worker spent on them, and its peak resident memory so far (MiB; None where
    the system does not say)."""

    rows: list[list[CampaignRow]]
    busy_s: float
    peak_rss_mib: float | None


def run_chunk(spec: CampaignSpec, indices: tuple[int, ...]) -> ChunkResult:
    """Samples ``indices`` of ``spec`` (one task: a worker's robots, gaits and kernels serve
    them all)."""
    started = time.perf_counter()
    rows = [run_sample(spec, index) for index in indices]
    return ChunkResult(rows=rows, busy_s=time.perf_counter() - started,
                       peak_rss_mib=peak_resident_mib())


def peak_resident_mib() -> float | None:
    """This process's peak resident memory (Linux's VmHWM; not ru_maxrss, which a spawned
    worker inherits from the process that started it across its exec)."""
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0  # kB
    return None
