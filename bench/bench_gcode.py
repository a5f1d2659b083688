"""G-code tip-path benchmark: the one-move-per-point writer against the split program.

Model: ``kitten_tet.mesh`` (92 mm, up +y) from ``../shared/data``, geodesic field, layers every
1.0 mm, remeshed at the line width, 2 contours per island, alpha 0.35 / beta 0.65 (the paper's
kitten). Before: :func:`toolpath_gcode` with the former default machine (rotation centre on the
platform top, ``singular_deg = 1e-6``, no limits, one move per point). After:
:func:`write_program` with the default profile (``profiles/table_table.toml``). For both, the
worst tip deviation is measured the same way: the written G-code is parsed back and every
move's five axes are interpolated linearly (:func:`tip_deviation`, 16 samples per move).

Run: ``.venv/bin/python bench/bench_gcode.py [--model yoga]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from curvelab.io import load_model
from curvelab.machine.gcode import (
    TableTable,
    parse_gcode,
    toolpath_gcode,
)
from curvelab.machine.profile import default_profile
from curvelab.machine.program import (
    PATH_BEGIN,
    PATH_END,
    tip_deviation,
    verify_program,
    write_program,
)
from curvelab.pipeline import SliceParams, slice_model
from curvelab.remesh import remesh_layers
from curvelab.toolpath import ToolpathParams, build_toolpath, plan_geometry, print_time

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
MODELS = {"kitten": "kitten_tet.mesh", "yoga": "YogaNew_genus2.tet"}


def _measure(text: str, machine: TableTable, z_low: float) -> dict:
    """Worst tip deviation, C range, Z range of the path moves of a written program."""
    g = parse_gcode(text, machine)
    lines = text.splitlines()
    if PATH_BEGIN in lines:
        lo, hi = lines.index(PATH_BEGIN) + 1, lines.index(PATH_END) + 1
        keep = (g["line"] > lo) & (g["line"] < hi)
        g = {k: v[keep] for k, v in g.items()}
    M = g["M"]
    dev, _ = tip_deviation(M[:-1], M[1:], machine)
    printing = ~g["rapid"][1:]
    return {
        "lines": len(lines),
        "moves": len(M),
        "worst_dev": float(dev.max()),
        "moves_over_tol": int((dev[printing] > 0.05).sum()),
        "moves_over_1mm": int((dev[printing] > 1.0).sum()),
        "C": (float(M[:, 4].min()), float(M[:, 4].max())),
        "Z_min": float(M[:, 2].min()),
        "printing_Z_below_limit": int((M[1:, 2][printing] < z_low).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", choices=sorted(MODELS), default="kitten")
    ap.add_argument("--layer-height", type=float, default=1.0, help="mm")
    ap.add_argument("--contours", type=int, default=2)
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh = load_model(SHARED / MODELS[args.model], up="+y")
    r = slice_model(mesh, SliceParams(layer_height=args.layer_height))
    layers, _ = remesh_layers(r.layers, 1.0)
    params = ToolpathParams(contours=args.contours, alpha=0.35, beta=0.65)
    geom, _ = plan_geometry(layers, params)
    tp = build_toolpath(geom, params, alpha=0.35, beta=0.65)
    floor = float((mesh.V @ mesh.up).min())
    print(
        f"{args.model}: {len(layers)} layers, {len(tp)} points "
        f"(toolpath {time.perf_counter() - t0:.1f} s)"
    )

    old = TableTable(singular_deg=1e-6)
    t0 = time.perf_counter()
    before_text = toolpath_gcode(tp, old, up=mesh.up, floor=floor)
    t_before = time.perf_counter() - t0
    prof = default_profile()
    z_low = prof.machine.limits[2][0]
    before = _measure(before_text, old, z_low)

    t0 = time.perf_counter()
    text, s = write_program(tp, prof, up=mesh.up, floor=floor)
    t_after = time.perf_counter() - t0
    after = _measure(text, prof.machine, z_low)
    t0 = time.perf_counter()
    v = verify_program(text, tp, prof, up=mesh.up, floor=floor)
    t_verify = time.perf_counter() - t0

    rows = [
        ("lines", "lines", "{:d}"),
        ("moves", "moves", "{:d}"),
        ("worst tip deviation, mm", "worst_dev", "{:.4f}"),
        ("printing moves > 0.05 mm off", "moves_over_tol", "{:d}"),
        ("printing moves > 1 mm off", "moves_over_1mm", "{:d}"),
        ("Z min, mm", "Z_min", "{:.3f}"),
        (f"printing moves with Z < {z_low:g}", "printing_Z_below_limit", "{:d}"),
    ]
    print(f"{'':32s} {'before':>14s} {'after':>14s}")
    for label, key, fmt in rows:
        print(f"{label:32s} {fmt.format(before[key]):>14s} {fmt.format(after[key]):>14s}")
    fc = "[{:.1f}, {:.1f}]"
    print(f"{'C range, deg':32s} {fc.format(*before['C']):>14s} {fc.format(*after['C']):>14s}")
    print(f"{'write, s':32s} {t_before:14.2f} {t_after:14.2f}")
    print(
        f"after: {s['moves_split']} moves added by splitting ({s['segments_split']} segments), "
        f"worst turn {s['worst_turn_deg']:.2f} deg, nozzle-vector error at the points "
        f"{s['max_direction_error_deg']:.3f} deg (singular cone {s['singular_deg']} deg), "
        f"C {s['c_turns']:.2f} turns max, {s['c_unwinds']} unwinds, "
        f"print time {s['print_time_s'] / 3600:.2f} h, of which the tip path alone needs "
        f"{s['print_time_tip_only_s'] / 3600:.2f} h (toolpath.print_time: "
        f"{print_time(tp, params)['total_s'] / 3600:.2f} h); the rest is rotation at "
        f"{prof.machine.rotary_feed:g} deg/min"
    )
    print(
        "axis ranges: "
        + ", ".join(f"{a} [{lo:.1f}, {hi:.1f}]" for a, (lo, hi) in s["axis_ranges"].items())
    )
    print(f"verify ({t_verify:.2f} s): ok={v['ok']} " + str({k: v[k] for k in v if k != "ok"}))


if __name__ == "__main__":
    main()
