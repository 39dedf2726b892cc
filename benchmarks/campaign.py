"""Campaign throughput: samples per second on a local pool of 1 and 2 workers (parallel
efficiency), on a Dask LocalCluster of 2 against the local pool of 2, and a worker's peak
resident memory; optionally how a worker's memory grows over many samples.

    python benchmarks/campaign.py [--samples 40] [--dask-samples 200] [--rounds 2]
                                  [--baseline PATH] [--memory 1000]

The workload is the same in every tree: the packaged default campaign's disturbances
(pushes, floors, body errors, perturbed starts), 4 steps, walked by one variant, the paper's
gait with DS thrust and the ERG (the packaged gait before the reserved designs). Each
campaign starts its workers afresh, as ``harpy campaign`` does, so the rates include their
start. A worker's peak memory is the largest child's peak resident set
(``RUSAGE_CHILDREN``), the same measure in every tree, and an upper bound: Linux keeps
ru_maxrss across the exec of a spawned worker, so it is at least the measuring process's
size when it started them (its own peak is the row below it). ``--memory N`` walks N
samples in one process, as a worker does, and prints its resident memory as it goes (this
tree only).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from compare import names_its_gaits, print_table, run

ROWS = {"local pool, 1 worker": "", "local pool, 2 workers": "",
        "Dask LocalCluster, 2 workers": "", "local pool, 2 workers (Dask's samples)": ""}
EFFICIENCY_ROW, DASK_ROW = "2 workers' parallel efficiency", "Dask / local pool (time per sample)"
MEMORY_ROW, MEASURING_ROW = "worker peak memory (MiB)", "the measuring process's peak (MiB)"
# The one variant: the paper's gait, by name where the tree names its gaits (before that
# it was the packaged gait, and a variant had no gait field).
VARIANT = '[[variant]]\nname = "thrust"\n'
PAPER_GAIT = 'gait = "paper"\n'


def workload(samples: int):
    """The default campaign's disturbances with the one variant, ``samples`` samples."""
    from harpy.campaign.spec import DEFAULT_SPEC, parse_spec

    text = DEFAULT_SPEC.read_text()
    text = text[:text.index("[[variant]]")] + VARIANT
    if names_its_gaits():
        text += PAPER_GAIT
    return parse_spec(text, "the benchmark's campaign").with_overrides(samples=samples)


def campaign_rate(samples: int, workers: int, scheduler: str | None) -> float:
    from harpy.campaign.campaign import run_campaign

    spec = workload(samples)
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        run_campaign(spec, Path(folder) / "campaign", workers=workers, scheduler=scheduler)
        return samples / (time.perf_counter() - started)


def measure(args: argparse.Namespace) -> dict[str, list[float]]:
    # A campaign's results import matplotlib for the figures, 1.4 s the first time in a
    # process: imported before any row is timed, so that the first row does not carry it
    # (it made the efficiency of 2 workers read above 1).
    import harpy.campaign.figures  # noqa: F401

    rates = {"local pool, 1 worker": campaign_rate(args.samples, 1, None),
             "local pool, 2 workers": campaign_rate(args.samples, 2, None)}
    if args.dask_samples:
        rates["Dask LocalCluster, 2 workers"] = campaign_rate(args.dask_samples, 2, "local")
        rates["local pool, 2 workers (Dask's samples)"] = campaign_rate(args.dask_samples, 2,
                                                                        None)
    samples = {row: [rate] for row, rate in rates.items()}
    samples[EFFICIENCY_ROW] = [rates["local pool, 2 workers"]
                               / (2 * rates["local pool, 1 worker"])]
    if args.dask_samples:
        samples[DASK_ROW] = [rates["local pool, 2 workers (Dask's samples)"]
                             / rates["Dask LocalCluster, 2 workers"]]
    # ru_maxrss is in KiB on Linux.
    samples[MEMORY_ROW] = [resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024]
    samples[MEASURING_ROW] = [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024]
    return samples


def resident_mib() -> float:
    """This process's resident memory now (Linux: /proc/self/statm)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * resource.getpagesize() / 2**20


def memory_growth(samples: int) -> None:
    """Walk ``samples`` samples in this process as a worker does; print its memory."""
    from harpy.campaign.sample import peak_resident_mib, run_sample

    spec = workload(samples)
    marks = sorted({1, 10, *range(0, samples + 1, max(samples // 10, 1))} - {0})
    print(f"{'samples':>8}{'resident MiB':>14}{'peak MiB':>10}{'s/sample':>10}")
    started = time.perf_counter()
    for index in range(samples):
        run_sample(spec, index)
        if index + 1 in marks:
            rate = (time.perf_counter() - started) / (index + 1)
            print(f"{index + 1:>8}{resident_mib():>14.1f}{peak_resident_mib():>10.1f}"
                  f"{rate:>10.3f}",
                  flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=40,
                        help="samples of the 1- and 2-worker rows (default 40)")
    parser.add_argument("--dask-samples", type=int, default=200,
                        help="samples of the Dask row and its local pool (0: none)")
    parser.add_argument("--memory", type=int, default=0, metavar="N",
                        help="then walk N samples in one process and print its memory")
    args, samples = run(parser, measure)
    print(f"{args.samples} samples ({args.dask_samples} for Dask) of the default campaign's"
          " disturbances, 4 steps, one variant (the paper's gait)")
    print_table("campaign", "samples/s", samples, ROWS, higher_is_better=True)
    print_table("ratios", "", samples, {EFFICIENCY_ROW: ">= 0.9", DASK_ROW: "<= 1.1"},
                higher_is_better=True)
    print_table("memory", "MiB", samples, {MEMORY_ROW: "", MEASURING_ROW: ""})
    if args.memory:
        memory_growth(args.memory)


if __name__ == "__main__":
    main()
