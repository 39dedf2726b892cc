"""Campaign throughput: samples per second on a local pool of 1 and 2 workers (parallel
efficiency) and on a Dask LocalCluster of 2 (its overhead against the local pool).

    python benchmarks/campaign.py [--samples 24] [--repeat 3]

The samples are the packaged default campaign's first ones (each walked by its variants).
Each run starts its workers afresh, as a campaign does; the table gives the median over
``--repeat`` runs. Baseline of the ratios: the local pool of 1 worker.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from harpy.campaign.campaign import run_campaign
from harpy.campaign.spec import load_spec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=24)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    spec = load_spec().with_overrides(samples=args.samples)
    engines = (("local pool, 1 worker", 1, None), ("local pool, 2 workers", 2, None),
               ("Dask LocalCluster, 2 workers", 2, "local"))
    rates: dict[str, float] = {}
    for label, workers, scheduler in engines:
        runs = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as folder:
                started = time.perf_counter()
                run_campaign(spec, Path(folder) / "campaign", workers=workers,
                             scheduler=scheduler)
                runs.append(args.samples / (time.perf_counter() - started))
        rates[label] = statistics.median(runs)
    baseline = rates["local pool, 1 worker"]
    print(f"{args.samples} samples x {len(spec.variants)} variants, {spec.steps} steps;"
          f" median of {args.repeat} runs")
    print(f"{'engine':<30}{'samples/s':>10}{'vs 1 worker':>13}{'efficiency':>12}")
    for label, workers, _ in engines:
        ratio = rates[label] / baseline
        print(f"{label:<30}{rates[label]:>10.3f}{ratio:>13.2f}{ratio / workers:>12.2f}")
    overhead = rates["local pool, 2 workers"] / rates["Dask LocalCluster, 2 workers"] - 1.0
    print(f"Dask against the local pool (2 workers): {100 * overhead:+.1f}% time per sample")


if __name__ == "__main__":
    main()
