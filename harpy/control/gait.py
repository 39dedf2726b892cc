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
import warnings
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from harpy.control.bezier import Bezier
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.errors import HarpyError
from harpy.params import Parameters

GAIT_FORMAT = "harpy-gait"
GAIT_VERSION = 1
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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1))
        return path

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str = "gait") -> Gait:
        if data.get("format") != GAIT_FORMAT:
            raise GaitFileError(f"{source} is not a harpy gait file (no format {GAIT_FORMAT!r})")
        if data.get("version") != GAIT_VERSION:
            raise GaitFileError(f"{source} has gait format version {data.get('version')};"
                                f" this harpy reads version {GAIT_VERSION}: redesign it with"
                                " `harpy gait design`")
        array = np.asarray
        return cls(
            bezier=Bezier(array(data["bezier_coefficients"])),
            theta_start=data["theta_start"], theta_end=data["theta_end"],
            step_length=data["step_length"], speed=data["speed"],
            ss_duration=data["ss_duration"], ds_duration=data["ds_duration"],
            q0=array(data["q0"]), v0=array(data["v0"]), ds_times=array(data["ds_times"]),
            ds_u=array(data["ds_u"]), ds_thrust=array(data["ds_thrust"]),
            ss_times=array(data["ss_times"]), ss_q=array(data["ss_q"]),
            ss_v=array(data["ss_v"]), ss_u=array(data["ss_u"]),
            params=data["params"], design=data.get("design", {}), source=source)


def load_gait(path: str | Path | None = None, params: Parameters | None = None) -> Gait:
    """Load a gait (the packaged default when ``path`` is None); warn if it was designed for
    other parameters than ``params`` (default: the default parameters)."""
    if path is None:
        text = files("harpy.control").joinpath("default_gait.json").read_text()
        source = "the packaged default gait"
    else:
        source = str(path)
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise GaitFileError(f"gait file {path} does not exist; design one with"
                                " `harpy gait design --out FILE`") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise GaitFileError(f"{source} is not valid JSON: {error}") from None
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
