"""A periodic gait: Bezier virtual constraints, the SS start state x_s0 and nominal DS inputs.

Gaits are written in the canonical labelling of the HZD literature: the stance leg is the
``right`` leg (``CANONICAL_STANCE``, defined with the robot) and the swing leg the ``left``;
the simulator relabels the legs with R_s^d at every impact, so one gait serves both legs.
Configurations are in the 7-DOF coordinates with the stance foot at the origin.

Saved as versioned JSON that records the parameters the gait was made for; loading it with
other parameters warns, since the gait is then no longer periodic for that model.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from harpy.control.bezier import Bezier
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.errors import HarpyError
from harpy.params import Parameters

GAIT_FORMAT = "harpy-gait"
GAIT_VERSION = 1
LIBRARY_FORMAT = "harpy-gait-library"  # a library of gaits (harpy.control.gait_library)
# The parameter sections a gait depends on (the controllers' own settings are not part of it).
GAIT_SECTIONS = ("body", "limits", "double_support")


def other_leg(leg: str) -> str:
    return "left" if leg == "right" else "right"


class GaitFileError(HarpyError):
    """A gait file is missing, not JSON, of another format, or of an unknown version."""


@dataclass(frozen=True)
class Gait:
    """One step of a periodic orbit (SS, impact, relabel, nominal DS), canonical labels.

    ``bezier`` rows are the actuated joints in B_e column order; ``theta_start`` and
    ``theta_end`` (m) are the phase variable (hip x minus stance-foot x) at the start and the
    end of SS, so that s = (theta - theta_start) / (theta_end - theta_start).
    """

    bezier: Bezier
    theta_start: float
    theta_end: float
    step_length: float          # m, stance foot to swing foot at touchdown
    speed: float                # m/s, step_length / (ss_duration + ds_duration)
    ss_duration: float          # s
    ds_duration: float          # s
    q0: np.ndarray              # x_s0 configuration (7,), both feet down
    v0: np.ndarray              # x_s0 velocity (7,), both feet at rest
    ds_times: np.ndarray        # (n,) s from the impact: start of each hold interval
    ds_u: np.ndarray            # (n, 4) N m, nominal DS joint torques, held
    ds_thrust: np.ndarray       # (n,) N, nominal DS thrust, held
    ss_times: np.ndarray        # (m,) s, the nominal SS trajectory from the optimiser
    ss_q: np.ndarray            # (m, 7)
    ss_v: np.ndarray            # (m, 7)
    ss_u: np.ndarray            # (m, 4)
    params: dict[str, Any]      # the GAIT_SECTIONS of Parameters.to_dict() it was made for
    design: dict[str, Any] = field(default_factory=dict)  # solver report: cost, CoT, time
    source: str = field(default="the gait", compare=False)  # for messages; not saved

    @property
    def theta_range(self) -> float:
        return self.theta_end - self.theta_start

    def phase(self, theta):
        """s(theta), 0 at the SS start and 1 at nominal touchdown."""
        return (theta - self.theta_start) / self.theta_range

    def nominal_ds_input(self, t: float) -> tuple[np.ndarray, float]:
        """Nominal DS (u, thrust) at time ``t`` after the impact (zero-order hold)."""
        k = int(np.clip(np.searchsorted(self.ds_times, t + 1e-12, side="right") - 1, 0,
                        len(self.ds_times) - 1))
        return self.ds_u[k].copy(), float(self.ds_thrust[k])

    def to_json(self) -> dict[str, Any]:
        return {
            "format": GAIT_FORMAT, "version": GAIT_VERSION,
            "canonical_stance": CANONICAL_STANCE,
            "bezier_coefficients": self.bezier.coefficients.tolist(),
            "theta_start": self.theta_start, "theta_end": self.theta_end,
            "step_length": self.step_length, "speed": self.speed,
            "ss_duration": self.ss_duration, "ds_duration": self.ds_duration,
            "q0": self.q0.tolist(), "v0": self.v0.tolist(),
            "ds_times": self.ds_times.tolist(), "ds_u": self.ds_u.tolist(),
            "ds_thrust": self.ds_thrust.tolist(),
            "ss_times": self.ss_times.tolist(), "ss_q": self.ss_q.tolist(),
            "ss_v": self.ss_v.tolist(), "ss_u": self.ss_u.tolist(),
            "params": self.params, "design": self.design,
        }

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_json())

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str = "gait") -> Gait:
        """The gait of a parsed gait file, after ``GaitSchema`` has checked every field."""
        values = GaitSchema(data, source).values
        return cls(bezier=Bezier(values.pop("bezier_coefficients")), source=source, **values)


class GaitSchema:
    """Checks every field of a parsed gait file: present, of its type, shape, finite and in
    range; ``values`` holds them as ``Gait`` takes them. The first problem raises a
    GaitFileError naming the field."""

    NUMBERS = ("theta_start", "theta_end", "step_length", "speed", "ss_duration",
               "ds_duration")
    # Array fields and their shapes; a letter is a length shared by the fields that use it.
    ARRAYS: ClassVar[dict[str, tuple]] = {
        "bezier_coefficients": (4, "M"), "q0": (7,), "v0": (7,), "ds_times": ("n",),
        "ds_u": ("n", 4), "ds_thrust": ("n",), "ss_times": ("m",), "ss_q": ("m", 7),
        "ss_v": ("m", 7), "ss_u": ("m", 4)}
    SPEED_TOLERANCE = 1e-6  # relative: speed is step_length / (ss + ds) by definition

    def __init__(self, data: object, source: str):
        self.source = source
        if not isinstance(data, dict):
            self._fail(f"holds a JSON {type(data).__name__}, not an object of gait fields")
        if data.get("format") != GAIT_FORMAT:
            raise GaitFileError(f"{source} is not a harpy gait file (no format {GAIT_FORMAT!r})")
        if data.get("version") != GAIT_VERSION:
            raise GaitFileError(f"{source} has gait format version {data.get('version')!r};"
                                f" this harpy reads version {GAIT_VERSION}: redesign it with"
                                " `harpy gait design`")
        missing = [key for key in (*self.NUMBERS, *self.ARRAYS, "canonical_stance", "params")
                   if key not in data]
        if missing:
            self._fail(f"lacks the field(s) {', '.join(missing)}")
        if data["canonical_stance"] != CANONICAL_STANCE:
            self._fail(f"has canonical_stance {data['canonical_stance']!r}: gaits are stored"
                       f" with the {CANONICAL_STANCE!r} leg in stance")
        self.values: dict[str, Any] = {key: self._number(data, key) for key in self.NUMBERS}
        self.lengths: dict[str, int] = {}
        self.values.update({key: self._array(data, key, shape)
                            for key, shape in self.ARRAYS.items()})
        params, design = data["params"], data.get("design", {})
        if not (isinstance(params, dict) and all(isinstance(section, dict)
                                                 for section in params.values())):
            self._fail(f"has params {params!r}: it must be an object of parameter sections")
        if not isinstance(design, dict):
            self._fail(f"has design {design!r}: it must be an object (the solver's report)")
        self.values.update(params=params, design=design)
        self._check_ranges()

    def _fail(self, problem: str):
        raise GaitFileError(f"{self.source} {problem}; redesign it with `harpy gait design`")

    def _number(self, data: dict, key: str) -> float:
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            self._fail(f"has {key} = {value!r}: it must be a finite number")
        return float(value)

    def _array(self, data: dict, key: str, shape: tuple) -> np.ndarray:
        value = data[key]
        if not _all_numbers(value):
            self._fail(f"has {key} with an entry that is not a number (strings, booleans and"
                       " null are not)")
        try:
            array = np.array(value, dtype=float)
        except ValueError:  # a ragged nesting
            self._fail(f"has a ragged {key}: its rows differ in length")
        if not np.isfinite(array).all():
            self._fail(f"has {key} with NaN or inf")
        expected = []
        for size in shape:
            if isinstance(size, str) and array.ndim == len(shape):
                size = self.lengths.setdefault(size, array.shape[len(expected)])
            expected.append(size)
        if array.shape != tuple(expected):
            self._fail(f"has {key} of shape {array.shape}, expected {tuple(expected)} (the"
                       " lengths of ds_times and of ss_times are shared by the DS and SS"
                       " arrays)")
        return array

    def _check_ranges(self) -> None:
        v = self.values
        for key in ("step_length", "speed", "ss_duration", "ds_duration"):
            if v[key] <= 0.0:
                self._fail(f"has {key} = {v[key]}: it must be > 0")
        if not v["theta_start"] < v["theta_end"]:
            self._fail(f"has theta_start = {v['theta_start']} m not below theta_end ="
                       f" {v['theta_end']} m: the phase variable must increase over SS")
        expected_speed = v["step_length"] / (v["ss_duration"] + v["ds_duration"])
        if not math.isclose(v["speed"], expected_speed, rel_tol=self.SPEED_TOLERANCE):
            self._fail(f"has speed {v['speed']} m/s, but step_length / (ss_duration +"
                       f" ds_duration) is {expected_speed:.6g} m/s")
        if v["bezier_coefficients"].shape[1] < 2:
            self._fail("has Bezier polynomials of degree 0: give at least two coefficients")
        for key, end in (("ds_times", v["ds_duration"]), ("ss_times", None)):
            times = v[key]
            if len(times) == 0 or abs(times[0]) > 1e-12 or np.any(np.diff(times) <= 0.0):
                self._fail(f"has {key} that do not start at 0 and increase")
            if end is not None and not times[-1] < end:
                self._fail(f"has {key} up to {times[-1]} s, past the DS duration {end} s")


def _all_numbers(value: object) -> bool:
    """True if ``value`` is a number or nested lists of numbers (not bools, not strings)."""
    if isinstance(value, list):
        return all(_all_numbers(item) for item in value)
    return isinstance(value, int | float) and not isinstance(value, bool)


# A gait's x_s0 must be DS-consistent: both feet down (m) and at rest (m/s).
FOOT_HEIGHT_TOLERANCE = 1e-4
FOOT_SPEED_TOLERANCE = 1e-3


def check_gait_fits(robot, gait: Gait) -> None:
    """GaitFileError unless x_s0 of ``gait`` has, on ``robot``, the stance foot at the origin,
    the swing foot on the ground, and both at rest: the DS phase holds both feet still."""
    for foot in (CANONICAL_STANCE, other_leg(CANONICAL_STANCE)):
        x, z = robot.foot_position(gait.q0, foot)
        speed = float(np.linalg.norm(robot.foot_velocity(gait.q0, gait.v0, foot)))
        if abs(z) > FOOT_HEIGHT_TOLERANCE or (foot == CANONICAL_STANCE
                                               and abs(x) > FOOT_HEIGHT_TOLERANCE):
            where = f"at ({x:.4f}, {z:.4f}) m" + (", not at the origin"
                                                  if foot == CANONICAL_STANCE else "")
            raise GaitFileError(f"{gait.source} starts (q0) with the {foot} foot {where}: both"
                                " feet must be on the ground (z = 0), the stance foot at the"
                                " origin; redesign it with `harpy gait design`")
        if speed > FOOT_SPEED_TOLERANCE:
            raise GaitFileError(f"{gait.source} starts (v0) with the {foot} foot moving at"
                                f" {speed:.4f} m/s: both feet must be at rest; redesign it"
                                " with `harpy gait design`")


def write_json(path: str | Path, data: Any) -> Path:
    """``data`` as the JSON of a gait or gait library file at ``path`` (folders made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
    return path


# The packaged gaits, by name: harpy/control/gaits/NAME.json.
GAITS = files("harpy.control") / "gaits"
DEFAULT_GAIT = "thrust"


def packaged_gaits() -> tuple[str, ...]:
    """The names of the packaged gaits."""
    return tuple(sorted(entry.name.removesuffix(".json") for entry in GAITS.iterdir()
                        if entry.name.endswith(".json")))


def read_gait_file(path: str | Path | None = None) -> tuple[Any, str]:
    """The parsed JSON of a gait or gait library file (a packaged one by name,
    ``packaged_gaits()``; the packaged default when ``path`` is None), and its source for
    messages."""
    name = DEFAULT_GAIT if path is None else str(path)
    if name in packaged_gaits():
        text = (GAITS / f"{name}.json").read_text()
        source = ("the packaged default gait" if name == DEFAULT_GAIT
                  else f"the packaged gait {name!r}")
    else:
        source = str(path)
        from harpy.errors import read_user_file

        text = read_user_file(path, "gait file", GaitFileError,
                              "; design one with `harpy gait design --out FILE`")
    try:
        return json.loads(text), source
    except json.JSONDecodeError as error:
        raise GaitFileError(f"{source} is not valid JSON: {error}") from None


def load_gait(path: str | Path | None = None, params: Parameters | None = None) -> Gait:
    """Load a gait: a file, a packaged gait by name (``packaged_gaits()``), or the packaged
    default when ``path`` is None; warn if it was designed for other parameters than
    ``params`` (default: the default parameters). A gait library's nominal gait is its
    gait (``harpy.control.gait_library.load_walking_gait`` loads the whole library)."""
    data, source = read_gait_file(path)
    if isinstance(data, dict) and data.get("format") == LIBRARY_FORMAT:
        from harpy.control.gait_library import GaitLibrary

        gait = GaitLibrary.from_json(data, source).nominal_gait
    else:
        gait = Gait.from_json(data, source)
    warn_if_made_for_other_parameters(gait, params or Parameters())
    return gait


def warn_if_made_for_other_parameters(gait: Gait, params: Parameters) -> None:
    """Warn when ``gait`` was designed for other body, limit or DS parameters than
    ``params``. Called where a gait is loaded and where it meets a robot (the simulator);
    the warning is issued from this one line, so that Python shows it once, not twice."""
    expected = params.to_dict()
    # A name the gait does not record is a parameter newer than the gait file, which the
    # design did not use (kinetic friction, for one): not a difference.
    differing = sorted(f"{section}.{name}" for section in GAIT_SECTIONS
                       for name in expected[section]
                       if gait.params.get(section, {}).get(name, expected[section][name])
                       != expected[section][name])
    if differing:
        warnings.warn(f"{gait.source} was designed for other parameters (differing: "
                      f"{', '.join(differing)}); it may not be periodic for this model",
                      stacklevel=1)
