"""The campaign's figures: success rate against push impulse per variant (with its Wilson
intervals), and success over (push impulse, push phase) per variant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from harpy.campaign.results import CampaignTable

PHASE_BINS = 5


def write_campaign_figures(results: CampaignTable, out: Path) -> list[Path]:
    """Both figures as PNG in ``out`` (drawn without pyplot: the backend is the caller's)."""
    spec = results.spec
    edges = results.impulse_edges()
    bins = results.impulse_bin(edges)
    centres = 0.5 * (edges[:-1] + edges[1:])
    paths = []

    figure = Figure(figsize=(6.4, 4.0), layout="constrained")
    axes = figure.subplots()
    for offset, variant in enumerate(spec.variants):
        rates = [results.success(variant.name, bins == k) for k in range(len(centres))]
        x = centres + (offset - (len(spec.variants) - 1) / 2) * 0.08 * (edges[1] - edges[0])
        has = [r.n > 0 for r in rates]
        value = np.array([r.value for r, h in zip(rates, has, strict=True) if h])
        low = np.array([r.interval[0] for r, h in zip(rates, has, strict=True) if h])
        high = np.array([r.interval[1] for r, h in zip(rates, has, strict=True) if h])
        axes.errorbar(x[has], value, yerr=[value - low, high - value], marker="o", capsize=3,
                      label=variant.name)
    axes.set_xlabel("push impulse (N s)")
    axes.set_ylabel("success rate")
    axes.set_ylim(-0.03, 1.03)
    axes.set_title(f"{len(results.samples)} paired samples, 95% Wilson intervals")
    axes.legend()
    paths.append(out / "success_vs_impulse.png")
    figure.savefig(paths[-1], dpi=110)

    phase_edges = np.linspace(0.0, 1.0, PHASE_BINS + 1)
    figure = Figure(figsize=(3.6 * len(spec.variants), 3.4), layout="constrained")
    axes = figure.subplots(1, len(spec.variants), squeeze=False)
    phase = results.column(spec.variants[0].name, "push_phase")
    phase_bin = np.clip(np.searchsorted(phase_edges, phase, side="right") - 1, 0,
                        PHASE_BINS - 1)
    for axis, variant in zip(axes[0], spec.variants, strict=True):
        success = results.column(variant.name, "success").astype(float)
        grid = np.full((PHASE_BINS, len(centres)), np.nan)
        for i in range(PHASE_BINS):
            for j in range(len(centres)):
                cell = (phase_bin == i) & (bins == j)
                if cell.any():
                    grid[i, j] = success[cell].mean()
        image = axis.pcolormesh(edges, phase_edges, grid, vmin=0.0, vmax=1.0, cmap="viridis")
        axis.set_title(variant.name)
        axis.set_xlabel("push impulse (N s)")
    axes[0][0].set_ylabel("push phase of single support")
    figure.colorbar(image, ax=axes[0].tolist(), label="success rate")
    paths.append(out / "success_map.png")
    figure.savefig(paths[-1], dpi=110)
    return paths
