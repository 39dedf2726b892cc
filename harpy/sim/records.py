"""What a walk records: per-sample logs at the control rate and one report per step, in
physical coordinates (the legs' real names, world x)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np

from harpy.control.supervisor import PHASE_DS, PHASE_SS
from harpy.control.vlip_erg import VlipSample
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, FEET

__all__ = ["PHASE_DS", "PHASE_SS"]  # the phases' codes in the trajectory


class VlipRecord(NamedTuple):
    """One SS sample of a VLIP/ERG controller: its VLIP quantities and the torques the
    joints applied (N m, canonical labels, B_e order)."""

    t: float          # s
    sample: VlipSample
    applied: np.ndarray


@dataclass(frozen=True)
class VlipLog:
    """The VLIP quantities of a run, one entry per SS sample (lengths m, forces N, torques
    N m in canonical labels, B_e order)."""

    t: np.ndarray
    length: np.ndarray
    reference: np.ndarray        # r(s)
    governed: np.ndarray         # w
    force: np.ndarray            # u_v the applied torques produce
    standard_force: np.ndarray   # u_v the standard control (w = r) asks
    mapped: np.ndarray           # (n, 4) Upsilon(u_v)
    mapped_standard: np.ndarray  # (n, 4) Upsilon(standard u_v)
    force_low: np.ndarray        # the effective u_v bounds of each sample
    force_high: np.ndarray
    erg_active: np.ndarray       # bool: the governor held w away from r
    applied: np.ndarray          # (n, 4) the torques the joints applied

    @classmethod
    def from_records(cls, records: list[VlipRecord]) -> VlipLog:
        n = len(ACTUATED_JOINT_NAMES)
        samples = [r.sample for r in records]
        force = np.array([s.force for s in samples])
        standard_force = np.array([s.standard_force for s in samples])
        dl_dq_b = np.array([s.dl_dq_b for s in samples]).reshape(-1, n)
        return cls(
            t=np.array([r.t for r in records]),
            length=np.array([s.length for s in samples]),
            reference=np.array([s.reference for s in samples]),
            governed=np.array([s.governed for s in samples]),
            force=force, standard_force=standard_force,
            mapped=dl_dq_b * force[:, None], mapped_standard=dl_dq_b * standard_force[:, None],
            force_low=np.array([s.force_bounds[0] for s in samples]),
            force_high=np.array([s.force_bounds[1] for s in samples]),
            erg_active=np.array([s.active for s in samples], dtype=bool),
            applied=np.array([r.applied for r in records]).reshape(-1, n))

    def arrays(self, prefix: str = "vlip_") -> dict[str, np.ndarray]:
        """The fields as named arrays, for an .npz beside the other samples."""
        return {prefix + f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "vlip_") -> VlipLog:
        return cls(**{f.name: arrays[prefix + f.name] for f in fields(cls)})


@dataclass(frozen=True)
class ContactEventRecord:
    """A foot changing contact mode: air, stick, slide (``impact`` marks a landing)."""

    t: float        # s
    foot: str       # physical foot
    before: str
    after: str


@dataclass(frozen=True)
class ImpactReport:
    """The step's touchdown impact. ``model`` is the physical one applied; ``admissible``
    says whether eq. (3)'s two-point answer (``all_stick_impulses``) is one the ground can
    give; ``impulses`` and ``modes`` are what the applied model gave. N s, physical feet."""

    model: str
    admissible: bool
    impulses: dict[str, list[float]]
    modes: dict[str, str]
    all_stick_impulses: dict[str, list[float]] | None


@dataclass(frozen=True)
class JointEvent:
    """A joint at its mechanical stop or beyond its rate limit."""

    t: float        # s
    joint: str      # physical joint name
    value: float    # rad or rad/s
    limit: float    # the bound it met


# The SS phases s over which a step's least swing-foot height is taken: away from lift-off
# and touchdown, where the foot is at the ground by design.
SWING_CLEARANCE_PHASES = (0.1, 0.9)


@dataclass
class StepReport:
    """One step: SS, impact, DS. Errors are distances to x_s0 in MPC scales (``state_distance``:
    hip x, hip z, torso pitch and their rates, each divided by its scale)."""

    index: int
    stance: str                 # physical stance leg during this step's SS
    t_start: float
    ss_duration: float = math.nan
    step_length: float = math.nan
    speed: float = math.nan
    impact: ImpactReport | None = None
    energy_lost: float = math.nan      # J, at impact
    post_impact_error: float = math.nan
    invariance_error: float = math.nan
    invariance_y: float = math.nan     # max |y| at the end of DS, rad
    invariance_dy: float = math.nan    # max |dy| at the end of DS, rad/s
    peak_torque: float = 0.0           # N m, applied
    peak_requested_torque: float = 0.0
    saturated_samples: int = 0
    peak_thrust: float = 0.0           # N, in DS
    peak_ss_thrust: float = 0.0        # N, in SS (push recovery)
    min_swing_height: float = math.inf  # m, over the SS phases SWING_CLEARANCE_PHASES
    max_swing_height: float = 0.0       # m
    ss_min_normal_force: float = math.inf
    ss_max_friction_ratio: float = 0.0
    ds_min_normal_force: dict[str, float] = field(default_factory=dict)
    ds_max_friction_ratio: dict[str, float] = field(default_factory=dict)
    contact_events: list[ContactEventRecord] = field(default_factory=list)
    slip: dict[str, float] = field(default_factory=lambda: dict.fromkeys(FEET, 0.0))  # m
    slid: bool = False                 # a foot slid on the ground (SS or DS)
    joint_limit_events: list[JointEvent] = field(default_factory=list)
    joint_rate_events: list[JointEvent] = field(default_factory=list)
    max_joint_rate: float = 0.0        # rad/s
    mpc_step_us_median: float = math.nan
    mpc_step_us_max: float = math.nan
    mpc_fallbacks: int = 0
    erg_active_fraction: float = math.nan
    pushed: bool = False
    gait_speed: float = math.nan       # m/s, the nominal speed of the gait its SS followed
    completed: bool = False


@dataclass
class WalkLog:
    """Samples at the control rate, in physical coordinates, and the step reports."""

    t: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    step: list[int] = field(default_factory=list)
    stance: list[str] = field(default_factory=list)
    stance_foot_x: list[float] = field(default_factory=list)  # m, world
    q: list[np.ndarray] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)
    # (left, right), each (tangential, normal) in N; arrays() makes them [l t, l n, r t, r n].
    forces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    modes: list[tuple[int, int]] = field(default_factory=list)  # (left, right) MODE_CODES
    s: list[float] = field(default_factory=list)
    steps: list[StepReport] = field(default_factory=list)
    section_states: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    vlip: list[VlipRecord] = field(default_factory=list)  # SS samples of a VLIP controller
    fell: bool = False
    fall_reason: str = ""
    fall_cause: str = ""  # one of hybrid.FALL_CAUSES
    fall_step: int | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        return {"t": np.array(self.t), "phase": np.array(self.phase), "step": np.array(self.step),
                "stance_is_left": np.array([s == "left" for s in self.stance]),
                "stance_foot_x": np.array(self.stance_foot_x),
                "q": np.array(self.q).reshape(-1, 7), "v": np.array(self.v).reshape(-1, 7),
                "u": np.array(self.u).reshape(-1, len(ACTUATED_JOINT_NAMES)),
                "thrust": np.array(self.thrust),
                "forces": np.array(self.forces).reshape(-1, 4),
                "modes": np.array(self.modes, dtype=int).reshape(-1, len(FEET)),
                "s": np.array(self.s), **VlipLog.from_records(self.vlip).arrays()}


def friction_ratio(force: Sequence[float]) -> float:
    """|tangential| / normal of a force (tangential, normal); infinite off the ground."""
    tangential, normal = force
    return abs(tangential) / normal if normal > 0 else math.inf
