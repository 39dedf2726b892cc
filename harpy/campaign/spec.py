"""A campaign spec: the distributions a robustness campaign draws from, read from TOML.

Every disturbance of a sample is one named ``Distribution``; each field of a sample is drawn
from its own generator, spawned from (campaign seed, sample index), so any sample can be
drawn again alone, in whatever order the samples run. Every controller variant walks the same sample
(paired comparison). The packaged ``default_campaign.toml`` documents every field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from harpy.control.gait import DEFAULT_GAIT, packaged_gaits
from harpy.errors import InputError, read_user_file
from harpy.sim.walk import MAX_INITIAL_NOISE, WalkOptions, check_step_count

DEFAULT_SPEC = files("harpy.campaign") / "default_campaign.toml"
MAX_SAMPLES = 1_000_000
# A normal's draws beyond this many standard deviations are drawn again: bounded draws
# (a mass error of -20 sd would be a negative mass), at a cost of 0.27% redrawn.
NORMAL_CUT = 3.0


@dataclass(frozen=True)
class Distribution:
    """``uniform`` on [a, b], ``normal`` (mean a, standard deviation b, cut at
    NORMAL_CUT standard deviations so that every draw has bounds), ``choice`` among
    ``values`` with equal weights, or ``fixed`` at a."""

    kind: str
    a: float = 0.0
    b: float = 0.0
    values: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "normal":
            while abs(z := rng.standard_normal()) > NORMAL_CUT:
                pass
            return self.a + self.b * float(z)
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        return self.a

    @property
    def low(self) -> float:
        """The smallest value it can draw."""
        if self.kind == "normal":
            return self.a - NORMAL_CUT * self.b
        return min(self.values) if self.kind == "choice" else self.a

    @property
    def high(self) -> float:
        """The largest value it can draw."""
        if self.kind == "normal":
            return self.a + NORMAL_CUT * self.b
        if self.kind == "choice":
            return max(self.values)
        return self.b if self.kind == "uniform" else self.a

    def describe(self) -> str:
        if self.kind == "uniform":
            return f"uniform [{self.a:g}, {self.b:g}]"
        if self.kind == "normal":
            return f"normal ({self.a:g}, sd {self.b:g}, cut at {NORMAL_CUT:g} sd)"
        if self.kind == "choice":
            return f"one of {list(self.values)}"
        return f"{self.a:g}"


# The walk options a [[variant]] may set: WalkOptions' fields other than those a sample
# draws or the campaign fixes (steps, the push, the initial noise and its seed).
VARIANT_OPTIONS = tuple(f.name for f in fields(WalkOptions)
                        if f.name not in ("steps", "push", "seed", "initial_noise"))


@dataclass(frozen=True)
class Variant:
    """A controller variant: the gait it walks (``harpy.control.gait.load_gait``'s name of a
    packaged gait, or a file) and the walk options it sets (``VARIANT_OPTIONS``: thrust in
    DS, the ERG in SS, ...); the others keep WalkOptions' defaults."""

    name: str
    gait: str = DEFAULT_GAIT
    options: dict[str, Any] = field(default_factory=dict)

    def walk_options(self, **sample: Any) -> WalkOptions:
        """The options of a walk of this variant, with the ``sample``'s own fields."""
        return WalkOptions(**self.options, **sample)

    @property
    def thrust(self) -> bool:
        return self.walk_options().thrust

    @property
    def erg(self) -> bool:
        return self.walk_options().erg

    @property
    def plant(self) -> str:
        return self.walk_options().plant


@dataclass(frozen=True)
class Comparison:
    """A paired comparison ``better`` minus ``baseline`` (variant names)."""

    better: str
    baseline: str


# The disturbance fields, their section in the spec, unit and meaning. Field k draws from
# the k-th generator spawned for a sample: append new fields, since inserting one would
# change every later field's draws.
FIELDS: dict[str, tuple[str, str, str]] = {
    "push_impulse": ("push", "N s", "impulse of the push on the torso COM"),
    "push_angle": ("push", "deg", "direction of the push from +x (forward), toward +z (up)"),
    "push_step": ("push", "step", "step in which the push comes (0 is the first)"),
    "push_phase": ("push", "-", "phase of single support at which it comes (0 to 1)"),
    "mu_s": ("floor", "-", "static friction coefficient of the floor"),
    "mu_k_ratio": ("floor", "-", "kinetic over static friction of the floor (0 to 1)"),
    "torso_mass_error": ("body", "-", "relative error of the torso mass (0.1 is 10% heavier)"),
    "hip_mass_error": ("body", "-", "relative error of the hip mass"),
    "leg_mass_error": ("body", "-", "relative error of each leg's mass"),
    "torso_com_x": ("body", "m", "forward offset of the torso COM off its axis"),
    "torso_com_z": ("body", "m", "offset of the torso COM along its axis (up)"),
    "initial_noise": ("initial", "scales", "perturbation of x_s0's rates, in MPC tracking"
                      " scales (harpy walk --initial-noise)"),
}
# Bounds every draw must respect: (low, high), inclusive.
BOUNDS: dict[str, tuple[float, float]] = {
    "push_impulse": (0.0, 5.0), "push_angle": (-360.0, 360.0), "push_phase": (0.0, 1.0),
    "mu_s": (1e-3, 2.0), "mu_k_ratio": (0.01, 1.0),
    "torso_mass_error": (-0.9, 10.0), "hip_mass_error": (-0.9, 10.0),
    "leg_mass_error": (-0.9, 10.0), "torso_com_x": (-0.1, 0.1), "torso_com_z": (-0.1, 0.1),
    "initial_noise": (0.0, MAX_INITIAL_NOISE),
}


def _key(name: str) -> str:
    """The spec's ``section.name`` of a field."""
    section = FIELDS[name][0]
    return f"{section}.{name.removeprefix(section + '_')}"


# Each section of the spec and the names in it, in FIELDS' order.
SECTION_NAMES = {section: {_key(name).split(".")[1] for name, (of, _, _) in FIELDS.items()
                           if of == section}
                 for section in dict.fromkeys(of for of, _, _ in FIELDS.values())}


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign walks: ``samples`` draws of the disturbances, each walked ``steps``
    steps by every variant, seeded by ``seed``."""

    samples: int
    seed: int
    steps: int
    distributions: dict[str, Distribution]
    variants: tuple[Variant, ...]
    comparisons: tuple[Comparison, ...]
    impulse_bins: int = 10
    source: str = field(default="", compare=False)

    def with_overrides(self, samples: int | None = None, seed: int | None = None
                       ) -> CampaignSpec:
        """The spec with ``samples`` and ``seed`` if given (``--samples``, ``--seed``)."""
        spec = replace(self, samples=self.samples if samples is None else samples,
                       seed=self.seed if seed is None else seed)
        spec.validate()
        return spec

    def validate(self) -> None:
        check_step_count(self.steps, "campaign.steps")
        for name, value in (("samples", self.samples), ("seed", self.seed)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"campaign.{name} = {value!r}: give a whole number >= 0")
        if not 1 <= self.samples <= MAX_SAMPLES:
            raise InputError(f"campaign.samples = {self.samples}: give 1 to {MAX_SAMPLES}")
        step = self.distributions["push_step"]
        if not (step.kind in ("fixed", "choice") and step.low >= 0 and step.high < self.steps
                and all(float(v).is_integer() for v in (*step.values, step.a))):
            raise InputError(f"push.step = {step.describe()}: give a whole step, or"
                             " { choice = [...] } of them, from 0 to"
                             f" {self.steps - 1} (campaign.steps = {self.steps})")

    def to_toml(self) -> str:
        """The spec as TOML that ``parse_spec`` reads back to an equal spec."""
        sections: dict[str, dict] = {section: {} for section in SECTION_NAMES}
        for name in FIELDS:
            section, short = _key(name).split(".")
            sections[section][short] = _distribution_value(self.distributions[name])
        return tomli_w.dumps({
            "campaign": {"samples": self.samples, "seed": self.seed, "steps": self.steps,
                         "impulse_bins": self.impulse_bins},
            **sections,
            "variant": [{"name": variant.name, "gait": variant.gait, **variant.options}
                        for variant in self.variants],
            "comparison": [{"better": comparison.better, "baseline": comparison.baseline}
                           for comparison in self.comparisons]})

    def draw(self, index: int) -> dict[str, float]:
        """The disturbances of sample ``index``, the same whenever it is drawn: each field
        from its own generator, so that changing one distribution leaves the others' draws
        as they were; and ``noise_seed``, the seed of the initial-state noise."""
        sequence = np.random.SeedSequence([self.seed, index])
        draws = {name: self.distributions[name].draw(np.random.default_rng(child))
                 for name, child in zip(FIELDS, sequence.spawn(len(FIELDS)), strict=True)}
        draws["noise_seed"] = int(sequence.generate_state(1)[0])
        return draws


def _distribution_value(dist: Distribution) -> float | dict[str, list[float]]:
    """``dist`` as the spec writes it: a number, or a table of one distribution."""
    if dist.kind == "fixed":
        return dist.a
    if dist.kind == "choice":
        return {"choice": list(dist.values)}
    return {dist.kind: [dist.a, dist.b]}


def _distribution(key: str, value: Any) -> Distribution:
    where = f"{key} = {value!r}"
    if isinstance(value, bool):
        raise InputError(f"{where}: give a number or a table such as {{ uniform = [0, 1] }}")
    if isinstance(value, int | float):
        _finite(where, [value])
        return Distribution("fixed", float(value))
    if not isinstance(value, dict) or len(value) != 1:
        raise InputError(f"{where}: give a number or one of {{ uniform = [low, high] }},"
                         " { normal = [mean, sd] }, { choice = [a, b, ...] }")
    (kind, numbers), = value.items()
    if kind not in ("uniform", "normal", "choice"):
        raise InputError(f"{where}: {kind!r} is not a distribution; use uniform, normal or"
                         " choice")
    if not isinstance(numbers, list) or not numbers:
        raise InputError(f"{where}: {kind} takes a list of numbers")
    _finite(where, numbers)
    numbers = [float(n) for n in numbers]
    if kind == "choice":
        return Distribution("choice", values=tuple(numbers))
    if len(numbers) != 2:
        raise InputError(f"{where}: {kind} takes two numbers, [low, high] or [mean, sd]")
    a, b = numbers
    if kind == "uniform" and not a <= b:
        raise InputError(f"{where}: the low end {a:g} is above the high end {b:g}")
    if kind == "normal" and not b >= 0:
        raise InputError(f"{where}: a standard deviation cannot be negative")
    return Distribution(kind, a, b)


def _finite(where: str, numbers: list) -> None:
    for n in numbers:
        if isinstance(n, bool) or not isinstance(n, int | float) or not math.isfinite(n):
            raise InputError(f"{where}: {n!r} is not a finite number")


def _table(values: dict, name: str, allowed: set[str], where: str) -> dict:
    given = values.get(name, {})
    if not isinstance(given, dict):
        raise InputError(f"{where}: {name} is not a section; write its values under [{name}]")
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown field(s) {unknown} in [{name}]; valid:"
                         f" {sorted(allowed)}")
    return given


def _variants(values: dict, where: str, folder: Path) -> tuple[Variant, ...]:
    """The [[variant]] tables; a gait file is resolved against the spec's ``folder``."""
    entries = values.get("variant", [])
    valid = ", ".join(("name", "gait", *VARIANT_OPTIONS))
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{where}: give at least one [[variant]] with a name (and any of"
                         f" {valid})")
    variants = []
    for entry in entries:
        if not isinstance(entry, dict) or set(entry) - {"name", "gait", *VARIANT_OPTIONS}:
            raise InputError(f"{where}: a [[variant]] has {valid}; got {entry!r}")
        name = entry.get("name")
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{where}: every [[variant]] needs a name, got {entry!r}")
        options = {key: value for key, value in entry.items() if key in VARIANT_OPTIONS}
        try:
            WalkOptions(**options).validate()
        except (InputError, TypeError) as error:
            raise InputError(f"{where}: variant {name!r}: {error}") from None
        gait = entry.get("gait", DEFAULT_GAIT)
        if not isinstance(gait, str) or not gait:
            raise InputError(f"{where}: variant {name!r}: gait = {gait!r}; give a packaged"
                             f" gait's name ({', '.join(packaged_gaits())}) or a gait file")
        if gait not in packaged_gaits():
            gait = str((folder / gait).resolve())
        variants.append(Variant(name, gait, options))
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: variant names repeat: {names}")
    return tuple(variants)


def _comparisons(values: dict, variants: tuple[Variant, ...], where: str
                 ) -> tuple[Comparison, ...]:
    names = [v.name for v in variants]
    comparisons = []
    entries = values.get("comparison", [])
    if not isinstance(entries, list):
        raise InputError(f"{where}: comparison = {entries!r}; write each as a [[comparison]]"
                         " table with better and baseline")
    for entry in entries:
        if not isinstance(entry, dict) or set(entry) != {"better", "baseline"}:
            raise InputError(f"{where}: a [[comparison]] has better and baseline (variant"
                             f" names), got {entry!r}")
        for role in ("better", "baseline"):
            if entry[role] not in names:
                raise InputError(f"{where}: comparison {role} = {entry[role]!r} is not a"
                                 f" variant; variants: {names}")
        if entry["better"] == entry["baseline"]:
            raise InputError(f"{where}: a comparison needs two different variants")
        comparisons.append(Comparison(entry["better"], entry["baseline"]))
    return tuple(comparisons)


def parse_spec(text: str, source: str, folder: Path | None = None) -> CampaignSpec:
    """The spec of TOML ``text`` (from ``source``, for messages; gait files are relative to
    ``folder``, default the folder of ``source``); InputError on a mistake."""
    where = f"campaign spec {source}"
    try:
        values = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"{where} is not valid TOML: {error}") from None
    unknown = sorted(set(values) - {"campaign", "variant", "comparison", *SECTION_NAMES})
    if unknown:
        raise InputError(f"{where}: unknown section(s) {unknown}; valid: campaign,"
                         f" {', '.join(SECTION_NAMES)}, variant, comparison")
    campaign = _table(values, "campaign", {"samples", "seed", "steps", "impulse_bins"}, where)
    sections = {name: _table(values, name, allowed, where)
                for name, allowed in SECTION_NAMES.items()}
    distributions = {}
    for name in FIELDS:
        key = _key(name)
        section, short = key.split(".")
        if short not in sections[section]:
            raise InputError(f"{where}: {key} is missing; give a number or a distribution")
        distributions[name] = _distribution(key, sections[section][short])
        low, high = BOUNDS.get(name, (-math.inf, math.inf))
        dist = distributions[name]
        if not (low <= dist.low and dist.high <= high):
            raise InputError(f"{where}: {key} = {dist.describe()} reaches outside"
                             f" [{low:g}, {high:g}] ({FIELDS[name][1]}); narrow it")
    for name in ("samples", "seed", "steps"):
        if name not in campaign:
            raise InputError(f"{where}: campaign.{name} is missing")
    bins = campaign.get("impulse_bins", 10)
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 100:
        raise InputError(f"{where}: campaign.impulse_bins = {bins!r}; give 1 to 100")
    variants = _variants(values, where, Path(source).parent if folder is None else folder)
    spec = CampaignSpec(samples=campaign["samples"], seed=campaign["seed"],
                        steps=campaign["steps"], distributions=distributions,
                        variants=variants,
                        comparisons=_comparisons(values, variants, where),
                        impulse_bins=bins, source=source)
    try:
        spec.validate()
    except InputError as error:
        raise InputError(f"{where}: {error}") from None
    return spec


def load_spec(path: str | Path | None = None) -> CampaignSpec:
    """The spec in ``path``, or the packaged default campaign."""
    if path is None:
        return parse_spec(DEFAULT_SPEC.read_text(), "the packaged default campaign",
                          Path.cwd())
    return parse_spec(read_user_file(path, "campaign spec", InputError), str(path))
