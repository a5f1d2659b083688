"""Metrics and comparison folders, written by ``curvelab metrics`` and ``curvelab compare``.

``metrics``: ``metrics.csv`` (one row per layer, the columns of
:func:`curvelab.metrics.row_fields`) and ``metrics.json`` (``{"kind": "metrics", "format": 1,
totals, params, timings, layers}``). ``compare``: ``compare.md`` (a Table-1-style Markdown table),
``compare.csv``, ``compare.json`` and ``layers_<method>.csv``.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path

from curvelab.folders._common import markdown_table, stamp

__all__ = ["COLUMNS", "rows_csv", "totals_table", "write_metrics_dir", "write_compare_dir"]

COLUMNS = (
    ("method", "method"),
    ("layers", "n_layers"),
    ("V_O", "V_O"),
    ("overhang area (mm^2)", "overhang_area_mm2"),
    ("V_U", "V_U"),
    ("VE (mm^3)", "VE_mm3"),
    ("S_E", "S_E"),
    ("thickness violations", "n_thickness_violations"),
    ("degenerate layers", "n_degenerate"),
)


def rows_csv(rows: list[dict]) -> str:
    """The per-layer rows as CSV."""
    from curvelab.metrics import row_fields

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=row_fields(), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def totals_table(results: dict) -> str:
    """A Markdown table, one row per method, of the totals in ``results`` (method -> totals)."""
    rows = [[{**tot, "method": m}[k] for _, k in COLUMNS] for m, tot in results.items()]
    return markdown_table([c for c, _ in COLUMNS], rows)


def write_metrics_dir(folder, m, extra: dict, *, slice_s: float) -> dict:
    """Write :class:`curvelab.metrics.LayerMetrics` ``m`` into ``folder``; returns the JSON."""
    from curvelab.io import atomic_write

    doc = {
        **stamp("metrics", 1),
        **extra,
        "totals": m.totals(),
        "params": asdict(m.params),
        "timings_s": {**{k: round(v, 4) for k, v in m.timings.items()}, "slice": round(slice_s, 4)},
        "layers": m.to_rows(),
    }
    atomic_write(Path(folder) / "metrics.csv", rows_csv(m.to_rows()))
    atomic_write(Path(folder) / "metrics.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return doc


def write_compare_dir(folder, comparison, *, title: str, extra: dict) -> tuple[str, dict]:
    """Write a :class:`curvelab.pipeline.Comparison` into ``folder``; returns (Markdown, JSON)."""
    from curvelab.io import atomic_write

    folder = Path(folder)
    results = {k: m.totals() for k, m in comparison.metrics.items()}
    md = f"{title}\n\n" + totals_table(results)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([k for _, k in COLUMNS])
    for method, tot in results.items():
        w.writerow([{**tot, "method": method}[k] for _, k in COLUMNS])
    doc = {**stamp("compare", 1), **extra, "totals": results, "timings_s": comparison.timings}
    atomic_write(folder / "compare.md", md)
    atomic_write(folder / "compare.csv", buf.getvalue())
    atomic_write(folder / "compare.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    for method, m in comparison.metrics.items():
        atomic_write(folder / f"layers_{method}.csv", rows_csv(m.to_rows()))
    return md, doc
