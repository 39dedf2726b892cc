"""Results on disk: a JSON summary and the arrays as one compressed ``.npz``, side by side."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def save(out: str | Path, summary_file: str, summary: dict[str, Any], arrays_file: str,
         arrays: dict[str, np.ndarray]) -> Path:
    """Write ``out/summary_file`` (JSON) and ``out/arrays_file`` (.npz); return the folder."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / summary_file).write_text(json.dumps(summary, indent=1))
    np.savez_compressed(out / arrays_file, **arrays)
    return out


def load(out: str | Path, summary_file: str, arrays_file: str
         ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The summary and the arrays that ``save`` wrote."""
    out = Path(out)
    summary = json.loads((out / summary_file).read_text())
    with np.load(out / arrays_file) as data:
        return summary, {key: data[key] for key in data.files}
