"""The campaign's table (``results.parquet``, one row per sample and variant), the journal
that keeps finished samples safe while a campaign runs, and the summary statistics.

Rows reach the journal (``parts/``, a Parquet file per sample, each written whole, synced to
the disk and renamed into place) as samples finish; ``results.parquet`` is the journal's rows
sorted by sample and variant order, rewritten whole the same way. Whatever stops a campaign,
both are valid tables of the samples finished so far, and ``done_samples`` tells a resumed
run where to go on. A part that cannot be read all the same (a disk that failed) is set
aside with a warning naming its sample, which a resumed run walks again; a
``results.parquet`` that cannot be read is refused, naming it.
"""

from __future__ import annotations

import contextlib
import shutil
import time
import warnings
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from harpy.campaign.sample import ERROR_CAUSE, INPUT_COLUMNS, CampaignRow, Outcome
from harpy.campaign.spec import CampaignSpec
from harpy.errors import InputError
from harpy.sim.outputs import replaced

RESULTS_FILE = "results.parquet"
PARTS_FOLDER = "parts"
PART_PREFIX = "part-"  # part-SAMPLE-TIME.parquet
# Columns that measure the computer, not the walk: left out when tables are compared.
TIMING_COLUMNS = ("wall_time_s",)
CONFIDENCE = 0.95

# Outcome's field annotations (strings, under postponed evaluation) as Arrow types.
_ARROW_TYPES = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(), "str": pa.string()}
SCHEMA = pa.schema(
    [("sample", pa.int64()), ("variant", pa.string()), ("thrust", pa.bool_()),
     ("erg", pa.bool_()),
     *((name, pa.int64() if name in ("push_step", "noise_seed") else pa.float64())
       for name in INPUT_COLUMNS),
     *((f.name, _ARROW_TYPES[f.type]) for f in fields(Outcome))])
COLUMNS = tuple(SCHEMA.names)


def rows_table(rows: list[CampaignRow]) -> pa.Table:
    return pa.Table.from_pylist([row.flat() for row in rows], schema=SCHEMA)


def _write_whole(table: pa.Table, path: Path) -> None:
    """Write ``path`` whole (``replaced``): never half a table."""
    with replaced(path) as file:
        pq.write_table(table, file)


class Journal:
    """Finished rows on disk as they arrive: each ``add`` (a sample's rows, seconds of
    walking) is one part, written whole before ``add`` returns."""

    def __init__(self, folder: Path):
        self.parts = folder / PARTS_FOLDER
        self.parts.mkdir(parents=True, exist_ok=True)

    def add(self, rows: list[CampaignRow]) -> None:
        if rows:
            name = f"{PART_PREFIX}{rows[0].sample:08d}-{time.time_ns()}.parquet"
            _write_whole(rows_table(rows), self.parts / name)


def _damage(error: Exception) -> str:
    """What pyarrow found wrong with a file, on one line."""
    return " ".join(str(error).split()) or type(error).__name__


def _read_part(path: Path) -> pa.Table | None:
    """The rows of a journal part, or None where it cannot be read: it is then set aside
    (``NAME.damaged``) with a warning that names its sample."""
    try:
        return pq.read_table(path, schema=SCHEMA)
    except (pa.ArrowException, OSError) as error:
        damaged = path.with_name(f"{path.name}.damaged")
        with contextlib.suppress(OSError):  # a folder read only: the warning says it all
            path.rename(damaged)
        sample = path.name.removeprefix(PART_PREFIX).split("-")[0]
        warnings.warn(f"{path} is damaged ({_damage(error)}); set aside as {damaged.name}:"
                      f" sample {int(sample) if sample.isdigit() else '?'} is walked again"
                      " by --resume", RuntimeWarning, stacklevel=3)
        return None


def _read_results(path: Path) -> pa.Table:
    try:
        return pq.read_table(path, schema=SCHEMA)
    except (pa.ArrowException, OSError) as error:
        raise InputError(f"{path} cannot be read ({_damage(error)}): restore it from a"
                         " copy, or move it away and run with --resume to walk its samples"
                         " again") from None


def read_rows(folder: Path) -> pa.Table:
    """Every finished row of ``folder``: ``results.parquet`` and the journal's parts, one
    row per (sample, variant) even if a sample was written twice."""
    tables = []
    results = folder / RESULTS_FILE
    if results.exists():
        tables.append(_read_results(results))
    parts = folder / PARTS_FOLDER
    if parts.is_dir():
        tables += [table for path in sorted(parts.glob(f"{PART_PREFIX}*.parquet"))
                   if (table := _read_part(path)) is not None]
    if not tables:
        return SCHEMA.empty_table()
    table = pa.concat_tables(tables)
    keys = zip(table.column("sample").to_pylist(), table.column("variant").to_pylist(),
               strict=True)
    errors = [cause == ERROR_CAUSE for cause in table.column("fall_cause").to_pylist()]
    kept: dict[tuple[int, str], int] = {}
    for position, key in enumerate(keys):
        # The first row of a (sample, variant), unless a later walk of it did not raise.
        if key not in kept or (errors[kept[key]] and not errors[position]):
            kept[key] = position
    return table.take(sorted(kept.values()))


def done_samples(table: pa.Table, spec: CampaignSpec) -> set[int]:
    """Samples whose every variant has its row and none raised (``ERROR_CAUSE``): a
    resume walks the others again."""
    count: dict[int, int] = {}
    for sample, cause in zip(table.column("sample").to_pylist(),
                             table.column("fall_cause").to_pylist(), strict=True):
        count[sample] = count.get(sample, 0) + (1 if cause != ERROR_CAUSE else 0)
    return {sample for sample, n in count.items() if n == len(spec.variants)}


def error_samples(table: pa.Table) -> list[int]:
    """Samples in which a walk raised instead of ending as a result (a bug)."""
    return sorted({sample for sample, cause in zip(
        table.column("sample").to_pylist(), table.column("fall_cause").to_pylist(),
        strict=True) if cause == ERROR_CAUSE})


def consolidate(folder: Path, spec: CampaignSpec) -> pa.Table:
    """Write ``results.parquet`` from everything finished, sorted by sample and the spec's
    variant order, and drop the journal it now holds."""
    table = read_rows(folder)
    order = {variant.name: k for k, variant in enumerate(spec.variants)}
    samples, variants = table.column("sample").to_pylist(), table.column("variant").to_pylist()
    rows = sorted(range(table.num_rows), key=lambda i: (samples[i], order.get(variants[i], -1)))
    # Typed: pyarrow has no take of an empty list's null type (a run that finished nothing).
    table = table.take(pa.array(rows, type=pa.int64()))
    _write_whole(table, folder / RESULTS_FILE)
    # With the parts, any half-written one a killed run left (``.NAME.partial``).
    shutil.rmtree(folder / PARTS_FOLDER, ignore_errors=True)
    return table


def find_row(folder: Path, sample: int, variant: str) -> CampaignRow | None:
    table = read_rows(folder)
    for record in table.to_pylist():
        if record["sample"] == sample and record["variant"] == variant:
            return CampaignRow.from_flat(record)
    return None


# ----------------------------------------------------------------- statistics
@dataclass(frozen=True)
class Rate:
    """A success rate with its Wilson score interval at CONFIDENCE."""

    successes: int
    n: int

    @property
    def value(self) -> float | None:
        return self.successes / self.n if self.n else None

    @cached_property  # a binomial test: computed once per rate
    def interval(self) -> tuple[float, float] | None:
        from scipy.stats import binomtest

        if not self.n:
            return None
        ci = binomtest(self.successes, self.n).proportion_ci(CONFIDENCE, method="wilson")
        return float(ci.low), float(ci.high)

    def to_dict(self) -> dict:
        return {"successes": self.successes, "n": self.n, "rate": self.value,
                "wilson_95": list(self.interval) if self.interval else None}


@dataclass(frozen=True)
class PairedDifference:
    """``better`` against ``baseline`` on the same samples, with McNemar's exact test (a
    two-sided binomial test of the discordant pairs)."""

    better: str
    baseline: str
    both: int
    only_better: int
    only_baseline: int
    neither: int

    @property
    def n(self) -> int:
        return self.both + self.only_better + self.only_baseline + self.neither

    @property
    def difference(self) -> float | None:
        return (self.only_better - self.only_baseline) / self.n if self.n else None

    @cached_property
    def mcnemar_p(self) -> float | None:
        from scipy.stats import binomtest

        discordant = self.only_better + self.only_baseline
        return float(binomtest(self.only_better, discordant).pvalue) if discordant else None

    def significant(self, tests: int = 1) -> bool:
        """``better`` succeeds more often, at 1 - CONFIDENCE shared by ``tests`` tests
        (Bonferroni)."""
        p = self.mcnemar_p
        return (p is not None and p < (1.0 - CONFIDENCE) / tests
                and self.only_better > self.only_baseline)

    def to_dict(self) -> dict:
        return {"better": self.better, "baseline": self.baseline, "pairs": self.n,
                "both_succeed": self.both, "only_better_succeeds": self.only_better,
                "only_baseline_succeeds": self.only_baseline, "neither": self.neither,
                "difference": self.difference, "mcnemar_exact_p": self.mcnemar_p,
                "significant_at_95": self.significant()}


class CampaignTable:
    """The rows of a campaign as arrays per variant, aligned by sample (paired)."""

    def __init__(self, table: pa.Table, spec: CampaignSpec):
        self.table, self.spec = table, spec
        done = done_samples(table, spec)
        self.samples = np.array(sorted(done), dtype=int)
        records = [r for r in table.to_pylist() if r["sample"] in done]
        self._columns: dict[str, dict[str, np.ndarray]] = {}
        for variant in spec.variants:
            mine = sorted((r for r in records if r["variant"] == variant.name),
                          key=lambda r: r["sample"])
            self._columns[variant.name] = {name: np.array([r[name] for r in mine])
                                           for name in COLUMNS}

    def column(self, variant: str, name: str) -> np.ndarray:
        return self._columns[variant][name]

    def success(self, variant: str, where: np.ndarray | None = None) -> Rate:
        success = self.column(variant, "success").astype(bool)
        if where is not None:
            success = success[where]
        return Rate(int(success.sum()), int(success.size))

    def paired(self, better: str, baseline: str, where: np.ndarray | None = None
               ) -> PairedDifference:
        a = self.column(better, "success").astype(bool)
        b = self.column(baseline, "success").astype(bool)
        if where is not None:
            a, b = a[where], b[where]
        return PairedDifference(better, baseline, int((a & b).sum()), int((a & ~b).sum()),
                                int((~a & b).sum()), int((~a & ~b).sum()))

    def impulse_edges(self) -> np.ndarray:
        """Equal bins over the range push impulses are drawn from (N s)."""
        dist = self.spec.distributions["push_impulse"]
        high = max(dist.high, dist.low + 1e-9)  # a fixed impulse: one narrow bin
        return np.linspace(dist.low, high, self.spec.impulse_bins + 1)

    def impulse_bin(self, edges: np.ndarray) -> np.ndarray:
        """The bin of each sample's push impulse (the same for every variant)."""
        impulse = self.column(self.spec.variants[0].name, "push_impulse")
        return np.clip(np.searchsorted(edges, impulse, side="right") - 1, 0, len(edges) - 2)


def summarise(results: CampaignTable) -> dict:
    """``summary.json``: success per variant with Wilson intervals, the fall causes, the
    paired comparisons with McNemar's test, the same per bin of push impulse, and the bins
    in which each comparison's difference is significant."""
    table, spec = results.table, results.spec
    n = len(results.samples)
    edges = results.impulse_edges()
    bins = results.impulse_bin(edges) if n else np.zeros(0, dtype=int)
    variants = {}
    for variant in spec.variants:
        causes = results.column(variant.name, "fall_cause")
        variants[variant.name] = {
            "gait": variant.gait, "options": dict(variant.options),
            "success": results.success(variant.name).to_dict(),
            "fall_causes": {str(c): int((causes == c).sum()) for c in sorted(set(causes))
                            if c},
            "samples_with_slip": int((results.column(variant.name, "slip_steps") > 0).sum()),
            # Eq. (3) is the rigid plant's: a soft contact has no impact to admit.
            "samples_with_inadmissible_impact": int(
                (results.column(variant.name, "inadmissible_impacts") > 0).sum())
            if variant.plant == "rigid" else None,
            "by_impulse": [results.success(variant.name, bins == k).to_dict()
                           for k in range(len(edges) - 1)],
        }
    comparisons = []
    for comparison in spec.comparisons:
        by_bin = [results.paired(comparison.better, comparison.baseline, bins == k)
                  for k in range(len(edges) - 1)]
        comparisons.append({
            **results.paired(comparison.better, comparison.baseline).to_dict(),
            "by_impulse": [pair.to_dict() for pair in by_bin],
            "significant_impulse_bins_n_s": [
                [float(edges[k]), float(edges[k + 1])] for k, pair in enumerate(by_bin)
                if pair.significant(tests=len(by_bin))],
        })
    return {
        "samples_done": n, "samples_requested": spec.samples, "complete": n == spec.samples,
        "samples_with_errors": error_samples(table),
        "seed": spec.seed, "steps": spec.steps, "confidence": CONFIDENCE,
        "impulse_edges_n_s": edges.tolist(), "variants": variants,
        "comparisons": comparisons,
        "legend": {
            "success": "the walk completed every step without a fall",
            "wilson_95": "95% Wilson score interval of the success rate",
            "difference": "paired: (only better succeeds - only baseline succeeds) / pairs",
            "mcnemar_exact_p": "McNemar's exact test: two-sided binomial test of the"
                               " discordant pairs",
            "significant_impulse_bins_n_s": "the impulse bins in which better succeeds"
                                            " more often, significant at 95% over all the"
                                            " bins together (Bonferroni)",
            "samples_with_errors": "samples in which a walk raised (a bug, not a fall):"
                                   " left out of the statistics, walked again by --resume",
        },
    }
