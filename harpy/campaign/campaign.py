"""A robustness campaign end to end: the folder, the samples still to do, the engine, and
the table, summary and figures of whatever finished.

The folder holds ``campaign.toml`` (the spec, written once the run can start), the journal
of finished rows, ``results.parquet``, ``summary.json`` and the figures, each written whole.
A campaign that stops (Ctrl-C, SIGTERM, a worker that dies, a full disk) leaves all of them
valid for the samples finished; run it again with ``resume`` and it does only the rest.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import pyarrow as pa

from harpy.campaign.engine import RunEnd, check_scheduler, make_engine, run_samples
from harpy.campaign.results import (
    RESULTS_FILE,
    TIMING_COLUMNS,
    CampaignTable,
    Journal,
    consolidate,
    done_samples,
    find_row,
    read_rows,
    summarise,
)
from harpy.campaign.sample import CampaignRow, Outcome, SampleSetup
from harpy.campaign.spec import CampaignSpec, Variant, parse_spec
from harpy.dynamics.kernel import check_settings
from harpy.errors import InputError, read_user_file, unknown_name
from harpy.sim.outputs import GrowingFolder, replaced

SPEC_FILE = "campaign.toml"
SUMMARY_FILE = "summary.json"


@dataclass(frozen=True)
class CampaignResult:
    """What a run of a campaign left in ``folder``."""

    folder: Path
    table: pa.Table
    summary: dict
    figures: list[Path]
    finished_now: int       # samples this run computed
    stopped: bool           # by the user, before the last sample
    failure: str | None     # a lost worker or cluster, if any


def folder_spec(folder: Path) -> CampaignSpec | None:
    """The spec of the campaign in ``folder``, or None if it holds none."""
    path = folder / SPEC_FILE
    if not path.is_file():
        return None
    return parse_spec(read_user_file(path, "campaign spec", InputError), str(path))


def check_folder(folder: Path, spec: CampaignSpec, resume: bool, option: str = "--out"
                 ) -> set[int]:
    """The samples already done in ``folder`` for ``spec``; InputError if the folder holds
    another campaign, or a campaign and ``resume`` is not asked."""
    existing = folder_spec(folder)
    if existing is None:
        if resume:
            raise InputError(f"{option} {folder}: there is no campaign to resume there (no"
                             f" {SPEC_FILE}); run without --resume to start one")
        return set()
    done = done_samples(read_rows(folder), existing)
    if not resume:
        raise InputError(f"{option} {folder} holds a campaign ({len(done)} of"
                         f" {existing.samples} samples done); pass --resume to complete it"
                         " or choose another folder")
    if existing != spec:
        raise InputError(f"{option} {folder} holds another campaign than the one asked (see"
                         f" its {SPEC_FILE}); resume it with the same spec, --samples and"
                         " --seed, or give no --spec to take the folder's")
    return done


def run_campaign(spec: CampaignSpec, out: str | Path, workers: int = 1,
                 scheduler: str | None = None, resume: bool = False,
                 progress: Callable[[int, int], Callable[[], None]] | None = None,
                 stop: Callable[[], bool] = lambda: False) -> CampaignResult:
    """Run (or with ``resume``, complete) ``spec`` into ``out`` on ``workers`` local
    processes or the Dask ``scheduler``. ``progress(done, total)`` returns the function to
    call as each sample finishes; ``stop()`` true stops the run, keeping what finished.

    Whatever is refused (the spec, the folder, the kernel settings, a scheduler that cannot
    be reached) is refused before anything is written."""
    spec.validate()
    text = _readable_toml(spec)
    check_settings()  # a bad HARPY_KERNELS would walk every sample into an error row
    check_scheduler(scheduler)
    with GrowingFolder(out, "campaign") as folder:
        done = check_folder(folder.path, spec, resume)
        todo = [index for index in range(spec.samples) if index not in done]
        engine = make_engine(workers, scheduler) if todo else None
        try:
            with replaced(folder.path / SPEC_FILE) as file:
                file.write(text.encode())
            advance = progress(len(done), spec.samples) if progress else (lambda: None)
            end = RunEnd(finished=0, stopped=False, failure=None)
            if engine is not None:
                end = run_samples(engine, spec, todo, Journal(folder.path), advance, stop)
        finally:
            if engine is not None:
                engine.close()
        return _write_results(folder.path, spec, end)


def _readable_toml(spec: CampaignSpec) -> str:
    """``campaign.toml`` of ``spec``; InputError where it would not read back as ``spec``
    (a variant name the reader refuses, say): a campaign that starts can be resumed."""
    text = spec.to_toml()
    if parse_spec(text, spec.source or "given") != spec:
        raise InputError(f"campaign spec {spec.source or 'given'}: it would not read back"
                         f" from its {SPEC_FILE} as it is")
    return text


def _write_results(folder: Path, spec: CampaignSpec, end: RunEnd) -> CampaignResult:
    table = consolidate(folder, spec)
    results = CampaignTable(table, spec)
    summary = summarise(results)
    summary.update(stopped=end.stopped, failure=end.failure,
                   run=(end.cost.to_dict(end.finished)
                        if end.cost is not None and end.finished else None))
    with replaced(folder / SUMMARY_FILE) as file:
        file.write(json.dumps(summary, indent=1).encode())
    # Here, not at the top: a worker imports this package to walk samples, not matplotlib.
    from harpy.campaign.figures import write_campaign_figures

    figures = write_campaign_figures(results, folder) if len(results.samples) else []
    return CampaignResult(folder=folder, table=table, summary=summary, figures=figures,
                          finished_now=end.finished, stopped=end.stopped, failure=end.failure)


def replay_setup(folder: str | Path, sample: int, variant: str | None
                 ) -> tuple[SampleSetup, Variant, CampaignRow | None]:
    """Sample ``sample`` of the campaign in ``folder``, the variant named (default the
    first), and its row in the table if it was walked."""
    folder = Path(folder)
    spec = folder_spec(folder)
    if spec is None:
        raise InputError(f"--campaign {folder}: no campaign there (no {SPEC_FILE})")
    if isinstance(sample, bool) or not isinstance(sample, int) or not 0 <= sample < spec.samples:
        raise InputError(f"--sample {sample!r}: the campaign in {folder} has samples 0 to"
                         f" {spec.samples - 1}")
    names = [v.name for v in spec.variants]
    if variant is None:
        chosen = spec.variants[0]
    elif variant in names:
        chosen = spec.variants[names.index(variant)]
    else:
        raise unknown_name("variant", variant, names)
    return SampleSetup.draw(spec, sample), chosen, find_row(folder, sample, chosen.name)


def compare_with_row(summary: dict, steps: int, folder: str | Path,
                     row: CampaignRow | None) -> str:
    """Whether a replayed walk's outcome is its campaign row's, timing aside."""
    if row is None:
        return f"this sample has no row in {folder} yet (the campaign has not walked it)"
    replayed = asdict(Outcome.from_summary(summary, steps))
    stored = asdict(row.outcome)
    differ = [name for name in stored if name not in TIMING_COLUMNS
              and not _same(stored[name], replayed[name])]
    if differ:
        return (f"DIFFERS from its row in {folder}/{RESULTS_FILE} in {', '.join(differ)}")
    return (f"the same outcome as its row in {folder}/{RESULTS_FILE}"
            f" (sample {row.sample}, {row.variant})")


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def cost_line(run: dict) -> str:
    """What this run's samples cost, in one line (``summary.json``'s ``run``)."""
    engine, peak = run["engine_overhead_s_per_sample"], run["worker_peak_rss_mib"]
    memory = f"; a worker's peak memory {peak:.0f} MiB" if peak is not None else ""
    return (f"{run['samples_per_s']:.2f} samples/s on {run['workers']} worker(s), chunks of"
            f" {run['chunk_size']}: {run['walk_s_per_sample']:.2f} s walking a sample,"
            f" {1e3 * run['sample_overhead_s']:.0f} ms setting it up, {1e3 * engine:.0f} ms"
            f" of engine overhead{memory}")


def headline(summary: dict) -> str:
    """Success per variant and each comparison, in a few lines."""
    lines = []
    for name, variant in summary["variants"].items():
        rate = variant["success"]
        if rate["n"]:
            low, high = rate["wilson_95"]
            lines.append(f"  {name:<16} {rate['successes']:>5}/{rate['n']:<5} walked"
                         f" {100 * rate['rate']:5.1f}% (95% CI {100 * low:.1f}-{100 * high:.1f}%)")
    for comparison in summary["comparisons"]:
        better, baseline = comparison["better"], comparison["baseline"]
        p = comparison["mcnemar_exact_p"]
        if p is None:
            lines.append(f"  {better} - {baseline}: no pair in which only one walked")
            continue
        line = (f"  {better} - {baseline}: {100 * comparison['difference']:+.1f} points over"
                f" {comparison['pairs']} pairs ({comparison['only_better_succeeds']} walked"
                f" only with {better}, {comparison['only_baseline_succeeds']} only with"
                f" {baseline}; McNemar p = {p:.2g})")
        bins = comparison["significant_impulse_bins_n_s"]
        line += (f"; significant in {len(bins)} of {len(comparison['by_impulse'])} bins of"
                 " push impulse (Bonferroni)")
        lines.append(line)
    if summary["samples_with_errors"]:
        lines.append(f"  ERRORS: a walk raised in sample(s) {summary['samples_with_errors']}"
                     " (see fall_reason in results.parquet); --resume walks them again")
    return "\n".join(lines)

