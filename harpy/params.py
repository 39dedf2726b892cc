"""Every number the model and its controllers are built from, in one typed place.

The body values are the paper's Table I (Dangol, Ramezani, Jalili). The paper gives no
friction coefficient, actuator limits, thrust bounds or double-support (DS) settings; the
defaults chosen here carry a one-sentence justification in their ``why`` metadata, which
``describe_parameters()`` prints and ``urdf/harpy.urdf`` records.

Parameters can be overridden from a TOML file with the same sections and names::

    [limits]
    torque_limit = 1.5      # N m

Units are SI throughout: kg, m, s, rad, N, N m.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harpy.errors import ParameterError, read_user_file


def _param(default: float, unit: str, meaning: str, why: str = "",
           at_most: tuple[float, str] | None = None) -> Any:
    """A dataclass field that carries its unit, meaning and (for non-paper values) a reason;
    ``at_most`` is a physical upper bound and the sentence that says why."""
    return field(default=default, metadata={"unit": unit, "meaning": meaning, "why": why,
                                            "at_most": at_most})


def _choice(default: str, choices: tuple[str, ...], meaning: str, why: str) -> Any:
    """A dataclass field naming one of ``choices`` (an engine's option), with its reason."""
    return field(default=default, metadata={"unit": "name", "meaning": meaning, "why": why,
                                            "at_most": None, "choices": choices})


@dataclass(frozen=True)
class BodyParameters:
    """Masses and lengths of the planar model (paper Table I)."""

    m_T: float = _param(0.300, "kg", "torso mass, a uniform rod of length 2 l_T above the hip")
    m_h: float = _param(0.200, "kg", "hip mass, a point mass at the hip joint")
    m_k: float = _param(0.100, "kg", "mass of each leg, split evenly between femur and tibia")
    l_T: float = _param(0.10, "m", "hip to torso centre of mass")
    l_1: float = _param(0.18, "m", "hip to knee (femur)")
    l_2a: float = _param(0.32, "m", "tibia bar of the lower-leg parallelogram")
    l_2b: float = _param(0.32, "m", "metatarsus bar of the lower-leg parallelogram")
    gravity: float = _param(9.81, "m/s^2", "gravitational acceleration, along -z")

    @property
    def femur_mass(self) -> float:
        return 0.5 * self.m_k

    @property
    def tibia_mass(self) -> float:
        return 0.5 * self.m_k

    @property
    def tibia_length(self) -> float:
        """Length of the virtual tibia, knee to foot, parallel to the parallelogram bars (m)."""
        return self.l_2a

    @property
    def total_mass(self) -> float:
        return self.m_T + self.m_h + 2.0 * self.m_k

    def _validate(self) -> None:
        _require_all_positive(self, "body")
        if not math.isclose(self.l_2a, self.l_2b):
            raise ParameterError(
                f"body.l_2a = {self.l_2a} m and body.l_2b = {self.l_2b} m differ: the lower leg"
                " is a parallelogram, whose two bars must be equal; set both to the same length."
            )


@dataclass(frozen=True)
class Limits:
    """Actuator, contact and joint limits (not in the paper: chosen here, with reasons)."""

    torque_limit: float = _param(
        2.0, "N m", "magnitude bound on each of the four joint torques",
        "Twice the static knee torque of the 0.7 kg robot standing on one bent leg"
        " (0.7 kg * 9.81 m/s^2 * 0.15 m ~ 1 N m), the size of a small hobby servo at stall.",
    )
    mu_s: float = _param(
        0.6, "-", "static friction coefficient between foot and ground",
        "Rubber on a laboratory floor measures 0.6 to 1.0; the low end keeps the plan safe.",
        at_most=(2.0, "no dry rubber contact exceeds about 1.5, and a cone wider than 2 leaves"
                 " the DS QP ill-conditioned (mu_s = 1e9 makes one MPC step take seconds)"),
    )
    mu_k: float = _param(
        0.5, "-", "kinetic friction coefficient of a sliding foot (at most mu_s)",
        "Rubber slides at 75 to 90% of its static coefficient; 0.5 against mu_s = 0.6.",
    )
    thrust_min: float = _param(
        -7.0, "N", "lowest thrust along the torso axis (negative pushes the torso toward the hip)",
        "Harpy carries coaxial thruster pairs, so thrust is signed; about one body weight"
        " (6.9 N) either way is what its ducted fans deliver at full throttle.",
    )
    thrust_max: float = _param(
        7.0, "N", "highest thrust along the torso axis (positive pushes hip-to-head)",
        "See thrust_min: symmetric bounds of about one body weight.",
    )
    hip_min: float = _param(-1.8, "rad", "lowest femur angle relative to the torso",
                            "About 100 degrees either way, the swing range of a hip servo horn.")
    hip_max: float = _param(1.8, "rad", "highest femur angle relative to the torso",
                            "See hip_min.")
    knee_min: float = _param(0.0, "rad", "lowest tibia angle relative to the femur (straight leg)",
                             "The knee does not hyperextend: the parallelogram stops at straight.")
    knee_max: float = _param(2.6, "rad", "highest tibia angle relative to the femur",
                             "About 150 degrees of flexion before the bars collide.")
    joint_velocity_limit: float = _param(
        30.0, "rad/s", "magnitude bound on each joint velocity",
        "No-load speed of a small geared servo (about 300 rpm).",
    )
    min_normal_force: float = _param(
        0.05, "N", "smallest normal force a foot in contact must carry (lambda_N >= this > 0)",
        "A margin of 1% of the body weight keeps 'in contact' strictly away from lift-off.",
    )

    def _validate(self) -> None:
        for name in ("torque_limit", "mu_s", "mu_k", "joint_velocity_limit",
                     "min_normal_force"):
            _require_positive(self, "limits", name)
        if not self.mu_k <= self.mu_s:
            raise ParameterError(
                f"limits.mu_k = {self.mu_k} is above limits.mu_s = {self.mu_s}: kinetic"
                " friction is at most static friction; lower mu_k or raise mu_s.")
        for low, high in (("thrust_min", "thrust_max"), ("hip_min", "hip_max"),
                          ("knee_min", "knee_max")):
            _require_ordered(self, "limits", low, high)


@dataclass(frozen=True)
class DoubleSupportSettings:
    """The extended double-support phase (paper section II-C)."""

    duration: float = _param(0.010, "s", "length of every DS phase", "The paper's 10 ms.",
                             at_most=(0.1, "a DS phase is a brief transfer of weight, ten"
                                      " times the paper's 10 ms at most, not a stance"))
    damping: float = _param(
        100.0, "1/s", "velocity-level constraint damping d of eq. (5)",
        "A 10 ms time constant, the DS duration: foot-velocity drift from round-off decays"
        " within one DS phase while the damped DAE stays non-stiff for a 1 ms step.",
    )

    def _validate(self) -> None:
        _require_positive(self, "double_support", "duration")
        if not self.damping >= 0.0:
            raise ParameterError(
                f"double_support.damping = {self.damping} 1/s is negative: a negative damping"
                " makes foot drift grow; use 0 (none) or a positive value."
            )


@dataclass(frozen=True)
class ErgSettings:
    """The explicit reference governor on the VLIP model (section II-E)."""

    vlip_force_min: float = _param(
        1.0, "N", "lowest VLIP leg force u_v",
        "The leg can only push on the ground; 15% of the weight keeps the stance foot loaded.",
    )
    vlip_force_max: float = _param(
        15.0, "N", "highest VLIP leg force u_v",
        "About 2.2 body weights: the packaged gait's crouched stance leg pushes up to 13.3 N"
        " (1.9 body weights) with the hip 0.31 m high.",
    )
    length_min: float = _param(0.30, "m", "shortest COM distance from the stance foot",
                               "A deep crouch: knees bent about 100 degrees.")
    length_max: float = _param(0.50, "m", "longest COM distance from the stance foot",
                               "Just below full extension of the 0.5 m leg.")
    kappa: float = _param(
        2000.0, "1/(s J)", "ERG gain kappa of eq. (12) (w' = kappa (Gamma - V) field)",
        "Large, as the ERG asks; discrete-time invariance is kept by halving the update.",
    )
    eta: float = _param(0.002, "m", "smoothing radius eta of the navigation field",
                        "A fraction of the 5 mm COM-distance variation along a step.")

    def _validate(self) -> None:
        _require_all_positive(self, "erg")
        for low, high in (("vlip_force_min", "vlip_force_max"), ("length_min", "length_max")):
            _require_ordered(self, "erg", low, high)


@dataclass(frozen=True)
class ControlSettings:
    """The one sampling rate of every controller (SS, ERG, DS MPC) and of the gait design's
    DS intervals, with zero-order hold between samples as on the robot."""

    rate: float = _param(
        1000.0, "Hz", "sampling rate of every controller",
        "1 kHz, a common servo-loop rate: ten samples per DS.",
        at_most=(10000.0, "a sample shorter than 100 us leaves no time for one MPC solve"
                 " (about 70 us warm-started)"),
    )

    @property
    def period(self) -> float:
        """The control period (s), 1 / rate."""
        return 1.0 / self.rate

    def _validate(self) -> None:
        _require_all_positive(self, "control")


@dataclass(frozen=True)
class MpcSettings:
    """The double-support predictive controller (section II-F).

    Tracking is on the six coordinates that fix a DS state given the feet: hip x, hip z,
    torso pitch and their rates; each is weighted by 1 / scale^2, so the state distance
    sqrt(sum ((x - x_ref) / scale)^2) counts in "scales". The same distance measures
    hybrid invariance at the end of DS.
    """

    horizon: int = _param(10, "samples", "prediction horizon", "The whole 10 ms DS phase.",
                          at_most=(100, "the dense QP grows with the square of the horizon;"
                                   " the DS phase never needs more samples"))
    input_block: int = _param(
        5, "samples", "samples over which the plan holds each input (move blocking)",
        "Five: two input moves over the 10 ms DS, the first re-planned at every sample. On"
        " 30 perturbed DS phases it ends nearer x_s0 than one move per sample (median 0.217"
        " against 0.230 scales) with a QP of 10 variables instead of 50.",
    )
    scale_position: float = _param(0.005, "m", "tracking scale of the hip position",
                                   "Half a centimetre: a tenth of the foot clearance.")
    scale_angle: float = _param(0.02, "rad", "tracking scale of the torso pitch",
                                "About one degree.")
    scale_velocity: float = _param(0.05, "m/s", "tracking scale of the hip velocity",
                                   "About a tenth of the walking speed.")
    scale_rate: float = _param(0.2, "rad/s", "tracking scale of the torso pitch rate",
                               "About a tenth of the torso rate change across a DS phase.")
    terminal_weight: float = _param(10.0, "-", "multiplier of the tracking weight at the end"
                                    " of DS (reaching x_s0)", "Ten: reaching x_s0 is the aim.")
    torque_increment_scale: float = _param(0.2, "N m", "scale of a joint-torque increment"
                                           " between samples", "A tenth of the torque limit.")
    thrust_increment_scale: float = _param(1.0, "N", "scale of a thrust increment between"
                                           " samples", "A seventh of the thrust bound.")
    slack_penalty: float = _param(1e6, "-", "weight of a violated state constraint in the"
                                  " fallback QP", "Large: violations only when unavoidable.")
    input_resolution: float = _param(
        1e-8, "N m, N", "resolution of the DS commands (torques and thrust)",
        "Finer than any motor driver (a 24-bit command over +-2 N m steps by 2.4e-7 N m);"
        " it also removes the last-bit run-to-run noise of the vectorised QP solver.",
    )
    friction_margin: float = _param(
        0.98, "-", "the MPC plans with mu_s times this (and twice lambda_min)",
        "The linearised contact forces err by about 1e-6 of their size over a sample; 2%"
        " keeps the true forces inside the cone with room to spare.",
        at_most=(1.0, "a margin above 1 plans outside the friction cone"),
    )

    def _validate(self) -> None:
        _require_all_positive(self, "mpc")
        if self.input_block > self.horizon:
            raise ParameterError(
                f"mpc.input_block = {self.input_block} samples is longer than mpc.horizon ="
                f" {self.horizon} samples: an input block is part of the horizon; give an"
                " input_block of at most the horizon.")


@dataclass(frozen=True)
class RecoverySettings:
    """Thrust in single support for push recovery (``WalkOptions.ss_thrust``; beyond the
    paper, whose thrusters are off in SS): the thrust holds the zero dynamics' momentum,
    the angular momentum sigma about the stance foot, on the gait's at the same phase."""

    rate: float = _param(
        20.0, "1/s", "rate at which the thrust removes a momentum error",
        "A 50 ms time constant, a tenth of SS: a push early in SS is undone before the"
        " body reaches the top of its arc over the stance foot.")
    arm_floor: float = _param(
        0.02, "m", "moment arm below which the thrust's effect on sigma counts as this",
        "Near the end of SS the thrust line passes close to the stance foot and thrust"
        " barely turns the body; 2 cm keeps the command bounded there.")
    friction_fraction: float = _param(
        0.8, "-", "the stance force stays inside mu_s times this",
        "A vertical thrust unloads the stance foot: a fifth of the cone is kept for the"
        " errors of the pinned model's force prediction.",
        at_most=(1.0, "a fraction above 1 thrusts the foot out of its cone"))
    min_normal_force: float = _param(
        1.0, "N", "least stance normal force the thrust leaves",
        "15% of the weight: the stance foot stays loaded while the thrust lifts the body.")

    def _validate(self) -> None:
        _require_all_positive(self, "recovery")


@dataclass(frozen=True)
class StepToStepSettings:
    """The event-based update of the next step over a gait library
    (``harpy.control.step_to_step``)."""

    gain: float = _param(
        0.5, "-", "share of the measured speed's deviation from the nominal the next gait takes",
        "Half: the next step walks halfway between the nominal gait and the library's gait"
        " for the speed the last step walked, so that the speed returns to the nominal in a"
        " few steps while the DS MPC corrects only the other half.",
        at_most=(1.0, "above 1 the next gait would overshoot the speed measured"))

    def _validate(self) -> None:
        # Zero is the regulator's own setting for "always the nominal gait".
        _require_non_negative(self, "step_to_step", "gain",
                              "give 0 (always the nominal gait) to 1")


@dataclass(frozen=True)
class DesignSettings:
    """Reserved authority and margins of the offline gait design (``harpy gait design``):
    the nominal cycle keeps away from the plant's limits so that feedback has authority left
    for the errors it meets (a push, a heavier body, a slippery floor)."""

    thrust_fraction: float = _param(
        0.5, "-", "DS thrust of the nominal cycle at most this fraction of its bounds",
        "Half the thruster is left to the DS MPC for an impact that brings more or less"
        " momentum than the nominal one; designed at the full bound, every DS sample of the"
        " walk sat at 6.8-7.0 N of 7 N and a 0.016 N s push felled it.",
        at_most=(1.0, "a fraction above 1 designs beyond the thruster's bounds"))
    ss_torque_fraction: float = _param(
        0.8, "-", "SS joint torques of the nominal cycle at most this fraction of the limit",
        "The I/O linearisation's PD terms correct errors with the remaining fifth (0.4 N m),"
        " what a 5 cm/s speed error or 0.05 rad of posture asks of them at 40 rad/s.",
        at_most=(1.0, "a fraction above 1 designs beyond the torque limit"))
    ds_torque_fraction: float = _param(
        0.8, "-", "DS joint torques of the nominal cycle at most this fraction of the limit",
        "See ss_torque_fraction: the DS MPC corrects the impact's errors with the rest;"
        " the rear knee sat at its limit in every DS sample of the full-bound design.",
        at_most=(1.0, "a fraction above 1 designs beyond the torque limit"))
    friction_fraction: float = _param(
        0.9, "-", "friction ratio of the nominal cycle at most this fraction of mu_s",
        "A tenth of the cone is left for the corrections of the DS MPC (0.54 of mu_s = 0.6);"
        " with 0.8 and the other reserves no gait was found at 0.55 m/s.",
        at_most=(1.0, "a fraction above 1 designs outside the friction cone"))
    joint_margin: float = _param(
        0.0139, "-", "fraction of each joint's range the nominal cycle keeps free at each end",
        "0.05 rad at the hips (range 3.6 rad): the full-bound design touched down with its"
        " swing hip on that margin; 0.025 with the other reserves left no gait at 0.55 m/s.",
        at_most=(0.4, "a margin of 0.4 at each end leaves a fifth of the range"))
    stall_margin: float = _param(
        0.15, "-", "least fraction of the SS start's zero-dynamics energy left on the way",
        "The zero dynamics keep sigma^2 / 2 (sigma, the angular momentum about the stance"
        " foot) above this fraction of its start value: a step then survives losing"
        " 1 - sqrt(1 - 0.15) = 8% of its starting sigma, about a 0.05 N s backward push"
        " early in SS (measured: 0.042 N s at phase 0.1); the full-bound design kept 7%"
        " and fell after 0.007 N s. 0.2 left no gait at 0.55 m/s.",
        at_most=(0.9, "the walk has to pass over the stance foot, which costs energy"))

    ensemble_size: int = _param(
        1, "plants", "members of the design's ensemble (1: the nominal plant alone)",
        "See harpy.control.gait_design.ensemble_members: the nominal plant, a top-heavy and"
        " a leg-heavy body, the nominal body on the most slippery floor. 1: with the"
        " reserves above no larger ensemble of the campaign's spread admits a gait (the"
        " torso COM +-5 mm alone does: 3 members, ensemble_mass_error 0).",
        at_most=(4, "the ensemble has four members"))
    ensemble_mass_error: float = _param(
        0.1, "-", "relative mass error of the ensemble's bodies",
        "The default campaign's +-10% of each mass.",
        at_most=(0.5, "a body half as heavy or half again is another robot"))
    ensemble_com_offset: float = _param(
        0.005, "m", "forward offset of the ensemble's torso COM",
        "The default campaign's +-5 mm.",
        at_most=(0.05, "half the torso's half-length"))
    ensemble_mu_s: float = _param(
        0.4, "-", "static friction of the ensemble's slippery floor",
        "The lowest mu_s of the default campaign (uniform 0.4 to 1.0).",
        at_most=(2.0, "a floor with more grip than limits.mu_s's bound is not a test"))

    def _validate(self) -> None:
        # Zero is a design choice here: a gait designed without the thruster, or with no
        # stall margin, joint margin or ensemble spread.
        for f in dataclasses.fields(self):
            _require_non_negative(self, "design", f.name,
                                  "give a share, a margin or a count of at least 0")
        if self.ensemble_size < 1:
            raise ParameterError("design.ensemble_size = 0: give 1 (the nominal plant) to 4")


@dataclass(frozen=True)
class MujocoSettings:
    """The MuJoCo plant (``harpy walk --plant mujoco``, ``harpy.sim.mujoco_plant``): its
    integration, its soft contact (MuJoCo's solref and solimp, named) and the sensors it
    gives the controllers. The body, the friction coefficient mu_s and the limits are the
    robot's; MuJoCo has one friction coefficient, so mu_k has no meaning there."""

    timestep: float = _param(
        2.5e-4, "s", "MuJoCo's integration step (a whole number of them per control period)",
        "Four per 1 ms control period and four per contact time constant (MuJoCo asks for"
        " two); at half of it the first SS ends at the same time and the speeds of a 10-step"
        " walk move by at most 1.2%, the soft walk's own step-to-step spread.",
        at_most=(1e-3, "a step longer than the 1 ms control period cannot hold its command"))
    integrator: str = _choice(
        "RK4", ("Euler", "implicit", "implicitfast", "RK4"), "MuJoCo's integrator",
        "The torso is unactuated and the SS zero dynamics carry the integration error to the"
        " touchdown: with RK4 the first SS ends within 0.1 ms of the rigid plant's (RK4 on the"
        " pinned model), with MuJoCo's first-order implicitfast 2.1 ms later.")
    solver: str = _choice(
        "Newton", ("PGS", "CG", "Newton"), "MuJoCo's constraint solver",
        "MuJoCo's default, and what it advises with elliptic cones: it converges in a few"
        " iterations on a 7-DOF model, and the forces are read out as the feet's sensors.")
    cone: str = _choice(
        "elliptic", ("pyramidal", "elliptic"), "MuJoCo's friction cone",
        "The elliptic cone is Coulomb's |lambda_T| <= mu_s lambda_N, the rigid plant's;"
        " MuJoCo's pyramid is an approximation of it.")
    impratio: float = _param(
        10.0, "-", "ratio of the friction to the normal impedance of a contact",
        "Friction harder than the normal contact, as MuJoCo advises against creep: a loaded"
        " foot well inside its cone creeps at 0.10 mm/s (median) against 0.24 mm/s at 1, and"
        " the first step ends nearer x_s0 (invariance error 0.075 against 0.109).")
    contact_time_constant: float = _param(
        1e-3, "s", "solref[0]: the time constant of the contact's spring and damper",
        "Four integration steps; the stance foot sinks 4 um under the robot (MuJoCo's default"
        " of 20 ms is a thick rubber sole). The packaged gait walks 20 steps from 0.5 to 1.25"
        " ms and falls after 5 and 4 at 1.5 and 2 ms: its DS, at its thrust bound, cannot"
        " also take up a landing spread over several of its 10 ms.")
    contact_damping_ratio: float = _param(
        1.0, "-", "solref[1]: the damping ratio of the contact's spring and damper",
        "Critical damping, MuJoCo's default: a landing foot neither bounces nor rings.")
    impedance_min: float = _param(
        0.9, "-", "solimp[0]: the contact's impedance at zero penetration",
        "MuJoCo's default: at first touch 90% of a contact's force is the rigid answer.",
        at_most=(0.9999, "MuJoCo clamps an impedance below 1 (a rigid contact)"))
    impedance_max: float = _param(
        0.95, "-", "solimp[1]: the contact's impedance at the width's penetration and beyond",
        "MuJoCo's default.",
        at_most=(0.9999, "MuJoCo clamps an impedance below 1 (a rigid contact)"))
    impedance_width: float = _param(
        1e-3, "m", "solimp[2]: the penetration over which the impedance goes from min to max",
        "MuJoCo's default, a millimetre: the foot sinks microns standing and a tenth of a"
        " millimetre landing, so the impedance stays near its minimum.")
    impedance_midpoint: float = _param(
        0.5, "-", "solimp[3]: the midpoint of the impedance's sigmoid over its width",
        "MuJoCo's default.",
        at_most=(1.0, "the midpoint is a fraction of the width"))
    impedance_power: float = _param(
        2.0, "-", "solimp[4]: the power of the impedance's sigmoid over its width",
        "MuJoCo's default.")
    foot_radius: float = _param(
        1e-5, "m", "radius of a foot's sphere (its centre is the foot frame)",
        "Point-like, as harpy's foot: a sphere rolls, moving the foot frame by the radius"
        " times the tibia's turn; at 1 mm the walk ran 8% faster than on the rigid plant"
        " (the first step's invariance error 0.57 against 0.075).",
        at_most=(0.02, "a foot larger than the 12 mm sphere drawn for it is another robot"))
    switch_force: float = _param(
        0.05, "N", "normal force above which a foot's contact switch reads closed",
        "1% of the weight, as limits.min_normal_force: a force-sensing sole's threshold,"
        " far above the solver's round-off and far below a landing's force (over 10 N).")
    stick_speed: float = _param(
        2e-3, "m/s", "a foot on the ground slipping slower than this sticks",
        "A soft contact creeps while it sticks: twice the 99th percentile (0.85 mm/s) of the"
        " creep of a loaded foot well inside its cone; at its cone's edge a foot slides at 5"
        " to 80 mm/s.")

    def _validate(self) -> None:
        for section_field in dataclasses.fields(self):
            if "choices" in section_field.metadata:
                _require_choice(self, "mujoco", section_field.name)
            else:
                _require_positive(self, "mujoco", section_field.name)
        _require_ordered(self, "mujoco", "impedance_min", "impedance_max")
        if self.contact_time_constant < 2.0 * self.timestep:
            raise ParameterError(
                f"mujoco.contact_time_constant = {self.contact_time_constant:g} s is shorter"
                f" than two steps of mujoco.timestep = {self.timestep:g} s, which MuJoCo would"
                " use instead; give a longer time constant or a shorter step.")


@dataclass(frozen=True)
class Parameters:
    """All parameters: ``Parameters()`` is the default set, ``Parameters.from_toml`` overrides."""

    body: BodyParameters = field(default_factory=BodyParameters)
    limits: Limits = field(default_factory=Limits)
    double_support: DoubleSupportSettings = field(default_factory=DoubleSupportSettings)
    erg: ErgSettings = field(default_factory=ErgSettings)
    mpc: MpcSettings = field(default_factory=MpcSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    design: DesignSettings = field(default_factory=DesignSettings)
    recovery: RecoverySettings = field(default_factory=RecoverySettings)
    step_to_step: StepToStepSettings = field(default_factory=StepToStepSettings)
    mujoco: MujocoSettings = field(default_factory=MujocoSettings)

    def __post_init__(self) -> None:
        for section_field in dataclasses.fields(self):
            section = getattr(self, section_field.name)
            section._validate()
            _require_at_most(section, section_field.name)
        samples = self.double_support.duration * self.control.rate
        if not (samples >= 1.0 and math.isclose(samples, round(samples), rel_tol=1e-9)):
            raise ParameterError(
                f"double_support.duration = {self.double_support.duration} s is {samples:g}"
                f" control periods at control.rate = {self.control.rate:g} Hz: the DS must"
                " be a whole number of periods (at least one): give a rate that is a multiple"
                f" of {1.0 / self.double_support.duration:g} Hz.")
        steps = self.control.period / self.mujoco.timestep
        if not (steps >= 1.0 and math.isclose(steps, round(steps), rel_tol=1e-9)):
            raise ParameterError(
                f"mujoco.timestep = {self.mujoco.timestep:g} s is {steps:g} steps of the"
                f" control period ({self.control.period:g} s): the period must be a whole"
                " number of MuJoCo steps; give a timestep that divides it.")

    @classmethod
    def from_dict(cls, values: dict[str, dict[str, float]]) -> Parameters:
        """Defaults overridden by ``{section: {name: value}}``; unknown names are an error."""
        if not isinstance(values, dict):
            raise ParameterError(f"parameters must be a table of sections, got {values!r}")
        sections = {}
        for section_field in dataclasses.fields(cls):
            given = values.get(section_field.name, {})
            if not isinstance(given, dict):
                raise ParameterError(
                    f"{section_field.name} = {given!r} is not a section: write its values"
                    f" under a [{section_field.name}] header")
            given = dict(given)
            section_type = section_field.default_factory
            if section_field.name == "mpc" and "rate" in given:
                raise ParameterError(
                    "mpc.rate is now control.rate, the one rate of every controller: move"
                    " it to a [control] section")
            valid = [f.name for f in dataclasses.fields(section_type)]
            unknown = sorted(set(given) - set(valid))
            if unknown:
                raise ParameterError(
                    f"unknown parameter(s) {unknown} in section [{section_field.name}];"
                    f" valid names: {valid}"
                )
            for name, value in given.items():
                choices = section_type.__dataclass_fields__[name].metadata.get("choices")
                if choices is not None:
                    if not isinstance(value, str):
                        raise ParameterError(
                            f"{section_field.name}.{name} = {value!r} is not a name; give"
                            f" one of {', '.join(map(repr, choices))}.")
                    continue
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ParameterError(
                        f"{section_field.name}.{name} = {value!r} is not a number; give"
                        f" {_in_unit(section_type, name)}."
                    )
                if section_type.__dataclass_fields__[name].type not in ("int", int):
                    given[name] = float(value)
                elif float(value).is_integer():
                    given[name] = int(value)
                else:
                    raise ParameterError(
                        f"{section_field.name}.{name} = {value!r} is not a whole number; give"
                        f" a count of {_unit(section_type, name)}."
                    )
            sections[section_field.name] = section_type(**given)
        unknown_sections = sorted(set(values) - set(sections))
        if unknown_sections:
            raise ParameterError(
                f"unknown parameter section(s) {unknown_sections}; valid sections:"
                f" {sorted(sections)}"
            )
        return cls(**sections)

    @classmethod
    def from_toml(cls, path: str | Path) -> Parameters:
        path = Path(path)
        text = read_user_file(path, "parameter file", ParameterError)
        try:
            values = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise ParameterError(f"parameter file {path} is not valid TOML: {error}") from None
        return cls.from_dict(values)

    def to_dict(self) -> dict[str, dict[str, float]]:
        return dataclasses.asdict(self)


def describe_parameters(params: Parameters | None = None) -> str:
    """A table of every parameter: section, name, value, unit, meaning and reason."""
    params = params or Parameters()
    lines = []
    for section_field in dataclasses.fields(params):
        section = getattr(params, section_field.name)
        lines.append(f"[{section_field.name}]")
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            shown = value if isinstance(value, str) else f"{value:g}"
            line = f"  {f.name:<22} {shown:>8} {f.metadata['unit']:<6} {f.metadata['meaning']}"
            lines.append(line)
            if f.metadata["why"]:
                lines.append(f"  {'':<38}why: {f.metadata['why']}")
            if f.metadata["at_most"]:
                bound, reason = f.metadata["at_most"]
                lines.append(f"  {'':<38}at most {bound:g}: {reason}")
    return "\n".join(lines)


def _unit(section_type: type, name: str) -> str:
    return next(f.metadata["unit"] for f in dataclasses.fields(section_type) if f.name == name)


def _with_unit(value: object, unit: str) -> str:
    text = f"{value:g}" if isinstance(value, float) else repr(value)
    return text if unit == "-" else f"{text} {unit}"


def _in_unit(section_type: type, name: str) -> str:
    """'a number in N m', or 'a dimensionless number' for a unit of '-'."""
    unit = _unit(section_type, name)
    return "a dimensionless number" if unit == "-" else f"a number in {unit}"


def _require_at_most(section: Any, section_name: str) -> None:
    for section_field in dataclasses.fields(section):
        bound = section_field.metadata.get("at_most")
        value = getattr(section, section_field.name)
        if bound is not None and not value <= bound[0]:
            unit = _unit(type(section), section_field.name)
            raise ParameterError(
                f"{section_name}.{section_field.name} = {_with_unit(value, unit)} is above"
                f" {_with_unit(bound[0], unit)}: {bound[1]}; give at most {bound[0]:g}.")


def _require_positive(section: Any, section_name: str, name: str) -> None:
    value = getattr(section, name)
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
        raise ParameterError(
            f"{section_name}.{name} = {_with_unit(value, _unit(type(section), name))} is not a"
            " positive finite number: masses, lengths, limits and durations must be > 0."
        )


def _require_non_negative(section: Any, section_name: str, name: str, hint: str) -> None:
    value = getattr(section, name)
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ParameterError(f"{section_name}.{name} = {value!r} is not a finite number >= 0;"
                             f" {hint}.")


def _require_all_positive(section: Any, section_name: str) -> None:
    for section_field in dataclasses.fields(section):
        _require_positive(section, section_name, section_field.name)


def _require_choice(section: Any, section_name: str, name: str) -> None:
    value = getattr(section, name)
    choices = section.__dataclass_fields__[name].metadata["choices"]
    if value not in choices:
        raise ParameterError(
            f"{section_name}.{name} = {value!r} is not one of {', '.join(map(repr, choices))};"
            " give one of them.")


def _require_ordered(section: Any, section_name: str, low: str, high: str) -> None:
    lower, upper = getattr(section, low), getattr(section, high)
    if not lower < upper:
        unit = _unit(type(section), low)
        raise ParameterError(
            f"{section_name}.{low} = {_with_unit(lower, unit)} is not below {section_name}.{high}"
            f" = {_with_unit(upper, unit)}: give a lower bound smaller than the upper bound."
        )
