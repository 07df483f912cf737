"""napari writer: a Points layer of localizations (the Fit widget's) to CSV."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .io.transactions import atomic_write_text


def write_localizations(path: str, data, attributes: dict) -> list[str]:
    """Write the layer's features (every fit column) as CSV; plain points as frame, y_px, x_px."""
    features = attributes.get("features")
    if features is not None and len(features):
        table = pd.DataFrame(features)
    else:  # points drawn by hand: their coordinates
        columns = ["frame", "y_px", "x_px"] if data.shape[1] == 3 else ["y_px", "x_px"]
        table = pd.DataFrame(data[:, -len(columns) :], columns=columns)
    target = Path(path)
    if target.suffix.lower() != ".csv":
        target = target.with_suffix(".csv")
    atomic_write_text(target, table.to_csv(index=False))
    return [str(target)]
