"""What a walk records: per-sample logs at the control rate and one report per step, in
physical coordinates (the legs' real names, world x)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, FEET

PHASE_SS, PHASE_DS = 0, 1
VLIP_COLUMNS = ("t", "length", "reference", "governed", "force", "standard_force",
                *(f"mapped_{j}" for j in range(4)), *(f"mapped_standard_{j}" for j in range(4)),
                "force_low", "force_high", "erg_active", *(f"applied_{j}" for j in range(4)))
VLIP_COLUMN = {name: i for i, name in enumerate(VLIP_COLUMNS)}  # name -> column of the log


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
    peak_thrust: float = 0.0
    min_swing_height: float = math.inf  # m, over 0.1 < s < 0.9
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
    forces: list[np.ndarray] = field(default_factory=list)  # [left t, left n, right t, right n]
    modes: list[tuple[int, int]] = field(default_factory=list)  # (left, right) MODE_CODES
    s: list[float] = field(default_factory=list)
    steps: list[StepReport] = field(default_factory=list)
    section_states: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    # One row per SS sample of a VLIP/ERG controller: t, l, r, w, u_v, u_v standard,
    # Upsilon(u_v) (4), Upsilon(u_v standard) (4), lowest and highest u_v, ERG active, the
    # applied torques (4, N m); torques in canonical labels (B_e order).
    vlip: list[tuple[float, ...]] = field(default_factory=list)
    fell: bool = False
    fall_reason: str = ""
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
                "s": np.array(self.s),
                "vlip": np.array(self.vlip).reshape(-1, len(VLIP_COLUMNS))}


def friction_ratio(force: np.ndarray) -> float:
    return abs(force[0]) / force[1] if force[1] > 0 else math.inf
