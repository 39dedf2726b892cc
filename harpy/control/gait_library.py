"""A library of gaits indexed by walking speed, whose members the walk interpolates step by
step (``harpy.control.step_to_step``), after the gait libraries of Da, Grizzle et al. on
MARLO.

Every member is a periodic gait of the same structure (Bezier degree, SS and DS samples),
designed with the same margins at its own speed (``harpy gait library``); between two
members every number of the gait is interpolated linearly in the speed, which keeps the
virtual constraints, x_s0 and the nominal DS inputs continuous in the speed.

Saved as versioned JSON holding the member gaits, slowest first.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from harpy.control.bezier import Bezier
from harpy.control.gait import (
    LIBRARY_FORMAT,
    Gait,
    GaitFileError,
    read_gait_file,
    warn_if_made_for_other_parameters,
    write_json,
)
from harpy.params import Parameters

LIBRARY_VERSION = 1


@dataclass(frozen=True)
class GaitLibrary:
    """Gaits of increasing ``speed`` (m/s); ``nominal`` is the index of the one the walk
    returns to."""

    gaits: tuple[Gait, ...]
    nominal: int
    source: str = "the gait library"

    def __post_init__(self) -> None:
        speeds = self.speeds
        if len(self.gaits) < 2 or np.any(np.diff(speeds) <= 0.0):
            raise GaitFileError(f"{self.source} needs two or more gaits of increasing speed,"
                                f" has speeds {speeds.tolist()}")
        if not 0 <= self.nominal < len(self.gaits):
            raise GaitFileError(f"{self.source} has nominal gait {self.nominal}; it holds"
                                f" gaits 0 to {len(self.gaits) - 1}")
        first = self.gaits[0]
        for gait in self.gaits[1:]:
            if (gait.bezier.degree != first.bezier.degree or gait.ss_q.shape != first.ss_q.shape
                    or gait.ds_u.shape != first.ds_u.shape
                    or gait.ds_duration != first.ds_duration):
                raise GaitFileError(f"{self.source} mixes gaits of different structure (Bezier"
                                    " degree, SS or DS samples, DS duration): design them with"
                                    " one `harpy gait library`")

    @property
    def speeds(self) -> np.ndarray:
        return np.array([gait.speed for gait in self.gaits])

    @property
    def nominal_gait(self) -> Gait:
        return self.gaits[self.nominal]

    def at(self, speed: float) -> Gait:
        """The gait at ``speed``, interpolated between the two members around it (the
        slowest or fastest member beyond them)."""
        speeds = self.speeds
        speed = float(np.clip(speed, speeds[0], speeds[-1]))
        k = int(np.clip(np.searchsorted(speeds, speed) - 1, 0, len(speeds) - 2))
        weight = (speed - speeds[k]) / (speeds[k + 1] - speeds[k])
        if weight == 0.0:
            return self.gaits[k]
        if weight == 1.0:
            return self.gaits[k + 1]
        return interpolate(self.gaits[k], self.gaits[k + 1], weight)

    def to_json(self) -> dict[str, Any]:
        return {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION, "nominal": self.nominal,
                "gaits": [gait.to_json() for gait in self.gaits]}

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_json())

    @classmethod
    def from_json(cls, data: object, source: str) -> GaitLibrary:
        if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
            raise GaitFileError(f"{source} is not a harpy gait library (no format"
                                f" {LIBRARY_FORMAT!r})")
        if data.get("version") != LIBRARY_VERSION:
            raise GaitFileError(f"{source} has library format version {data.get('version')!r};"
                                f" this harpy reads version {LIBRARY_VERSION}: make it again"
                                " with `harpy gait library`")
        members = data.get("gaits")
        nominal = data.get("nominal")
        if not isinstance(members, list) or isinstance(nominal, bool) or not isinstance(
                nominal, int):
            raise GaitFileError(f"{source} needs a list of gaits and the index of its nominal"
                                " one")
        gaits = tuple(Gait.from_json(member, f"{source}, gait {k}")
                      for k, member in enumerate(members))
        return cls(gaits=gaits, nominal=nominal, source=source)



def nominal_gait(walking: Gait | GaitLibrary) -> Gait:
    """The gait a walk of ``walking`` starts with: a library's nominal, or the gait."""
    return walking.nominal_gait if isinstance(walking, GaitLibrary) else walking


def load_walking_gait(path: str | Path | None = None, params: Parameters | None = None
                      ) -> Gait | GaitLibrary:
    """What a walk follows: the gait or gait library in a file or packaged under a name
    (``harpy.control.gait.read_gait_file``), warned of as ``load_gait`` does."""
    data, source = read_gait_file(path)
    if isinstance(data, dict) and data.get("format") == LIBRARY_FORMAT:
        walking = GaitLibrary.from_json(data, source)
        nominal = walking.nominal_gait
    else:
        walking = nominal = Gait.from_json(data, source)
    warn_if_made_for_other_parameters(nominal, params or Parameters())
    return walking


def design_library(robot, targets, speeds: tuple[float, ...], members=None,
                   progress=None) -> GaitLibrary:
    """A library of gaits of ``targets`` (``harpy.control.gait_design.GaitTargets``) at each
    of ``speeds`` (m/s, the targets' own among them: the nominal gait), each designed with
    the same margins and ensemble ``members``; ``progress(speed, gait)`` after each."""
    from dataclasses import replace as with_speed

    from harpy.control.gait_design import design_gait

    speeds = tuple(sorted(speeds))
    if targets.speed not in speeds:
        raise GaitFileError(f"the library's speeds {list(speeds)} must include the targets'"
                            f" speed {targets.speed} m/s, its nominal gait")
    # A continuation in speed: the nominal gait first, then outward, each from the designed
    # gait nearest in speed (IPOPT finds a neighbour in a few dozen iterations).
    designed: dict[float, Gait] = {}
    for speed in sorted(speeds, key=lambda speed: (abs(speed - targets.speed), speed)):
        nearest = min(designed, key=lambda done: abs(done - speed), default=None)
        gait = design_gait(robot, with_speed(targets, speed=speed), members=members,
                           initial=designed.get(nearest))
        designed[speed] = replace(gait, source=f"the library's gait at {speed} m/s")
        if progress is not None:
            progress(speed, designed[speed])
    return GaitLibrary(gaits=tuple(designed[speed] for speed in speeds),
                       nominal=speeds.index(targets.speed))


def interpolate(a: Gait, b: Gait, weight: float) -> Gait:
    """The gait (1 - weight) a + weight b, every number of it (design reports aside)."""
    values = {}
    for item in fields(Gait):
        first, second = getattr(a, item.name), getattr(b, item.name)
        if item.name == "bezier":
            values[item.name] = Bezier((1 - weight) * first.coefficients
                                       + weight * second.coefficients)
        elif isinstance(first, float | np.ndarray):
            values[item.name] = (1 - weight) * first + weight * second
    return replace(a, **values, design={}, source=f"{a.source} to {b.source} at {weight:.3f}")
