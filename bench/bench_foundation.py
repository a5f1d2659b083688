"""Foundation benchmark: operators, factorisation, field solves and layer extraction.

Prints, for the kitten (55k tets) and a ~100k-tet tetrahedralisation of kitten_nf20k.off,
medians over repeats and the ratios the targets are stated in:

* a repeated field solve (divergence + Poisson solve) within 2x of the bare triangular solves
  of the same factorisation (the floor);
* all layers of the 100k-tet model at 0.5 mm extracted in under 2 s.

Run: ``.venv/bin/python bench/bench_foundation.py [--repeats N]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from curvelab.field import FieldSolver, gradient_operator
from curvelab.io import load_model
from curvelab.layers import layer_values, slice_field
from curvelab.tetmesh import find_base

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def timed(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def bench(name, mesh, repeats, solver_name="auto"):
    base = find_base(mesh)
    _, t_grad = timed(lambda: gradient_operator(mesh.V, mesh.T), repeats)
    # assembly + factorisation
    solver, t_setup = timed(lambda: FieldSolver(mesh, base, solver=solver_name), repeats)
    H = solver.heat_direction()
    _, t_heat = timed(lambda: solver.heat(), repeats)
    rng = np.random.default_rng(0)
    R = rng.uniform(0.5, 1.5, mesh.n_tets)
    X = H * R[:, None]
    _, t_field = timed(lambda: solver.poisson(X), max(repeats, 5))
    b = solver.divergence(X)[solver.interior]
    _, t_floor = timed(lambda: solver.solve_floor(b), max(repeats, 5))
    f = solver.field()
    values = layer_values(f.phi, 0.5)
    slice_field(mesh, f.phi, values[:2], grad=f.grad, thickness=False)  # warm the edge cache
    layers, t_layers = timed(
        lambda: slice_field(mesh, f.phi, values, grad=f.grad, thickness=False), repeats
    )
    _, t_thick = timed(
        lambda: slice_field(mesh, f.phi, values, grad=f.grad, thickness=True), repeats
    )
    print(
        f"\n{name}: {mesh.n_vertices} vertices, {mesh.n_tets} tets, {len(layers)} layers at "
        f"0.5 mm; solver {solver.solver}"
    )
    rows = [
        ("gradient operator assembly", t_grad),
        ("solver set-up (L, div, Poisson factorisation)", t_setup),
        ("heat solve (M + tL factorised once)", t_heat),
        ("field solve: div + Poisson solve", t_field),
        ("floor: bare solve (triangular solves of the factor)", t_floor),
        ("extract all layers (no thickness)", t_layers),
        ("extract all layers + thickness", t_thick),
    ]
    for label, t in rows:
        print(f"  {label:48s} {t * 1e3:9.1f} ms")
    print(f"  {'ratio field solve / floor':48s} {t_field / t_floor:9.2f}  (target <= 2)")
    print(f"  {'layers extracted':48s} {t_layers:9.2f} s  (target < 2 s at 100k tets)")
    return t_field / t_floor, t_layers


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solver", default="auto", help="auto, cholmod, superlu or amg")
    args = ap.parse_args()
    kitten = load_model(SHARED / "kitten_tet.mesh", up="+y")
    bench("kitten_tet.mesh", kitten, args.repeats, args.solver)
    t0 = time.perf_counter()
    big = load_model(SHARED / "kitten_nf20k.off", up="+y", scale=46, target_tets=100_000)
    print(f"\n(tetrahedralised kitten_nf20k.off x46 in {time.perf_counter() - t0:.1f} s)")
    bench("kitten_nf20k.off x46", big, args.repeats, args.solver)


if __name__ == "__main__":
    main()
