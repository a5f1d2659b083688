"""TetGen against fTetWild on the shared surfaces: time, tets, volume error (medians of 3).

The volume error is |V(tets) - V(surface)| / V(surface) with V(surface) the enclosed volume of
the input triangles; TetGen keeps the surface, so its error is round-off; fTetWild's result lies
within an envelope of 1e-3 x the bounding-box diagonal.

Run: ``.venv/bin/python bench/bench_mesher.py``
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from curvelab.io import read_surface
from curvelab.mesher import tetrahedralize, tetrahedralize_robust
from curvelab.tetmesh import tet_volumes

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
MODELS = (("kitten_nf20k.off", 46.0792), ("3holes_genus3.off", 100.0), ("eight_genus2.off", 100.0))


def enclosed(V, F) -> float:
    return abs(np.einsum("ij,ij->", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]]))) / 6


def main() -> None:
    print("| surface | mesher | tets | time (s, median of 3) | volume error |")
    print("|---|---|---:|---:|---:|")
    for name, scale in MODELS:
        V, F = read_surface(SHARED / name)
        V = V * scale
        ref = enclosed(V, F)
        for label, fn in (("TetGen", tetrahedralize), ("fTetWild", tetrahedralize_robust)):
            times, out = [], None
            for _ in range(3):
                t0 = time.perf_counter()
                out = fn(V, F, target_tets=100_000)
                times.append(time.perf_counter() - t0)
            Vt, Tt = out
            err = abs(tet_volumes(Vt, Tt).sum() - ref) / ref
            t = statistics.median(times)
            print(f"| {name} x{scale:g} | {label} | {len(Tt)} | {t:.2f} | {err:.2e} |")


if __name__ == "__main__":
    main()
