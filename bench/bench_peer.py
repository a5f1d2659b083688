"""Peer benchmark: curvelab against compas_slicer on the same surfaces, side by side.

Both tools go from a closed triangle surface to toolpath points in ONE process each, with the
same layer height and up axis:

* compas_slicer 0.8.0 (``../shared/peers/``): heat-geodesic field on the surface (one
  multi-source solve, the correct configuration), iso-curves, RDP, print points;
* curvelab: ``pipeline.load_model`` (surface -> TetGen, default resolution: ~97k tets for the
  kitten), ``pipeline.slice_model`` (geodesic field, layers), ``pipeline.plan_toolpath`` (one
  contour, nozzle vectors; no collision check) on the layers split near their boundary
  (``toolpath.layers_for_contours``, as ``curvelab plan`` does; ``bench_toolpath.py
  --mesh-check`` compares the contours with a remesh's). The baseline (``--baseline-root``)
  runs the same steps with another checkout's code (``--baseline-remesh``: remeshing the
  layers at the line width instead, the path before the split).

Runs are interleaved A B A B (A B C with ``--baseline-root``); each round prints the wall-time
and peak-memory (max RSS of the child process and of the processes it waited for: the larger of
its own ``getrusage`` ``RUSAGE_SELF`` and ``RUSAGE_CHILDREN`` ``ru_maxrss`` at exit, so
curvelab's forked TetGen counts) ratios
curvelab / compas_slicer, and curvelab's stage split. The field is checked: the fraction of
vertices whose field value lies more than 1 mm below their height (compas_slicer's
``field_below_height_frac`` uses the same 1 mm margin above its base band).

compas_slicer is installed into its own virtualenv under ``.peers/`` (git-ignored; never a
project dependency) on the first run.

Run: ``.venv/bin/python bench/bench_peer.py [--pairs 2] [--models kitten,3holes]
[--curvelab-root DIR] [--baseline-root DIR] [--workers 2 --baseline-workers 1]``
(``--curvelab-root``: run another checkout's ``curvelab`` package; ``--baseline-root``: also
run that one in every round, e.g. the code before a change, so that before, after and the peer
are measured side by side; ``--workers``: curvelab's processes for the split and the contours,
``plan_toolpath(workers=...)``; compas_slicer runs on one core either way, so the CPU ratio
is printed beside the wall ratio).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
PEERS = SHARED / "peers"
VENV = ROOT / ".peers" / "compas_slicer"
WHEEL = "compas_slicer-0.8.0-py3-none-any.whl"

#: name -> (surface file, up axis for curvelab, compas_slicer's --up, scale flags for each side)
MODELS = {
    "kitten": ("kitten_nf20k.off", "+y", "y", ["--scale", "46.0792"], ["--fit-extent", "92"]),
    "3holes": ("3holes_genus3.off", "+z", "z", ["--scale", "100"], ["--scale", "100"]),
}


def ensure_peer() -> Path:
    """The compas_slicer virtualenv's python, creating it from the shared wheel if missing."""
    py = VENV / "bin" / "python"
    if py.exists():
        return py
    print(f"installing compas_slicer into {VENV} ...", flush=True)
    subprocess.run(["python3", "-m", "venv", str(VENV)], check=True)
    subprocess.run([str(VENV / "bin" / "pip"), "install", "-q", str(PEERS / WHEEL)], check=True)
    return py


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_child(cmd: list[str], env=None) -> tuple[float, float, float, str]:
    """Run ``cmd``; returns (wall seconds, peak RSS MB, CPU seconds of that child, stdout).

    CPU seconds (user + system, from the growth of RUSAGE_CHILDREN) depend less on the load of
    the shared machine than wall time."""
    c0 = _children_cpu()
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    out, err = p.communicate()
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - c0
    # RUSAGE_CHILDREN's ru_maxrss is the max over all children so far, so each child reports
    # its own getrusage(RUSAGE_SELF) peak on stderr at exit
    rss_mb = float("nan")
    if p.returncode != 0:
        raise RuntimeError(f"{cmd[:3]} failed ({p.returncode}):\n{err[-2000:]}")
    for line in err.splitlines():  # written by the child itself (see curvelab_once / peer)
        if line.startswith("MAXRSS_KB "):
            rss_mb = int(line.split()[1]) / 1024
    return wall, rss_mb, cpu, out


def result_line(out: str) -> dict:
    for line in out.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT ") :])
    raise RuntimeError("no RESULT line in the output")


# -- the curvelab side (runs in its own process) -----------------------------------------------
def curvelab_once(path: str, up: str, scale: float, remesh: bool = False, workers: int = 1) -> dict:
    """Surface file to toolpath points through the pipeline API; per-stage seconds."""
    t_start = time.perf_counter()

    from curvelab import pipeline
    from curvelab.pipeline import SliceParams
    from curvelab.toolpath import ToolpathParams

    timings = {"import": time.perf_counter() - t_start}
    t = time.perf_counter()
    mesh = pipeline.load_model(path, up=up, scale=scale)
    timings["load_tetgen"] = time.perf_counter() - t
    sliced = pipeline.slice_model(mesh, SliceParams(layer_height=1.0))
    timings["field"] = sliced.timings["field_s"]
    timings["layers"] = sliced.timings["layers_s"]
    t = time.perf_counter()
    params = ToolpathParams(alpha=0, beta=1, contours=1)
    if remesh:
        tp = pipeline.plan_toolpath(mesh, sliced.layers, params, collision=False)
    else:  # split where the contours run instead (plan_toolpath's default since the change)
        more = {"workers": workers} if workers > 1 else {}  # a baseline may predate it
        tp = pipeline.plan_toolpath(
            mesh, sliced.layers, params, collision=False, contour_mesh="split", **more
        )
    timings["toolpath"] = time.perf_counter() - t
    for k, v in tp.timings.items():
        timings["  " + k.removesuffix("_s")] = v
    timings["process_total"] = time.perf_counter() - t_start
    # compas_slicer's check: below (height - top of the base band - 1 mm)
    band = float(mesh.height[sliced.field.base].max()) if len(sliced.field.base) else 0.0
    below = sliced.field.phi < mesh.height - band - 1.0
    return {
        "n_tets": int(mesh.n_tets),
        "n_vertices": int(mesh.n_vertices),
        "n_layers": len(sliced.layers),
        "n_points": int(len(tp.toolpath.points)),
        "field_below_height_frac": round(float(below.mean()), 4),
        "times_s": {k: round(v, 3) for k, v in timings.items()},
    }


def _print_own_rss():
    import resource

    kb = max(
        resource.getrusage(w).ru_maxrss for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )
    print(f"MAXRSS_KB {kb}", file=sys.stderr)


# -- driver ------------------------------------------------------------------------------------
def peer_cmd(py: Path, model: str) -> list[str]:
    surface, _, up, _, peer_scale = MODELS[model]
    code = (
        "import runpy, sys, resource, atexit\n"
        "atexit.register(lambda: print('MAXRSS_KB', max(resource.getrusage(w).ru_maxrss for w in"
        " (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)), file=sys.stderr))\n"
        f"sys.argv = {[str(PEERS / 'run_compas_slicer.py'), str(SHARED / 'data' / surface)]!r}"
        f" + {peer_scale + ['--up', up, '--layer-height', '1.0', '--quiet', '--out']!r}"
        " + [sys.argv[1]]\n"
        f"runpy.run_path({str(PEERS / 'run_compas_slicer.py')!r}, run_name='__main__')\n"
    )
    return [str(py), "-c", code, str(ROOT / "out" / "peer_compas_slicer" / model)]


def curvelab_cmd(model: str, remesh: bool = False, workers: int = 1) -> list[str]:
    surface, up, _, scale, _ = MODELS[model]
    cmd = [sys.executable, __file__, "--one", str(SHARED / "data" / surface), "--up", up, *scale]
    return cmd + (["--remesh"] if remesh else []) + ["--workers", str(workers)]


def _stage_line(name: str, res: dict) -> str:
    return (
        f"  {name}: {res['n_tets']} tets, {res['n_layers']} layers, {res['n_points']} points, "
        f"below height {res['field_below_height_frac']:.2%}; stages "
        + ", ".join(f"{k.strip()} {v:.2f}" for k, v in res["times_s"].items())
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2, help="A B pairs per model")
    ap.add_argument("--models", default="kitten,3holes")
    ap.add_argument("--curvelab-root", default=None, help="checkout whose curvelab package runs")
    ap.add_argument(
        "--baseline-root",
        default=None,
        help="also run this checkout's curvelab in every round (before/after in one run)",
    )
    ap.add_argument(
        "--baseline-remesh",
        action="store_true",
        help="the baseline remeshes the layers at the line width (the path before the split)",
    )
    ap.add_argument("--no-peer", action="store_true", help="curvelab only (no ratios)")
    ap.add_argument(
        "--workers", type=int, default=1, help="curvelab's processes for the contours (default 1)"
    )
    ap.add_argument("--baseline-workers", type=int, default=1, help="the same for the baseline")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)  # child: one curvelab run
    ap.add_argument("--up", default="+z", help=argparse.SUPPRESS)
    ap.add_argument("--scale", type=float, default=1.0, help=argparse.SUPPRESS)
    ap.add_argument("--remesh", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        res = curvelab_once(a.one, a.up, a.scale, a.remesh, a.workers)
        print("RESULT " + json.dumps(res), flush=True)
        _print_own_rss()
        return

    def env_for(root):
        env = dict(os.environ)
        env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
        return env

    root = Path(a.curvelab_root).resolve() if a.curvelab_root else ROOT
    base = Path(a.baseline_root).resolve() if a.baseline_root else None
    print(f"curvelab from {root}" + (f"; baseline from {base}" if base else ""))
    py = None if a.no_peer else ensure_peer()
    nan = float("nan")
    for model in a.models.split(","):
        rows = []
        for pair in range(a.pairs):
            bw = bm = bc = pc = nan
            if base is not None:  # order per round: baseline, curvelab, compas_slicer
                bcmd = curvelab_cmd(model, a.baseline_remesh, a.baseline_workers)
                bw, bm, bc, bout = run_child(bcmd, env=env_for(base))
                bres = result_line(bout)
            cw, cm, cc, cout = run_child(curvelab_cmd(model, workers=a.workers), env=env_for(root))
            cres = result_line(cout)
            pw, pm, pres = nan, nan, {}
            if py is not None:
                pw, pm, pc, pout = run_child(peer_cmd(py, model))
                pres = result_line(pout)
            rows.append((cw, cm, pw, pm, bw, bm, cc, pc, bc))
            print(
                f"{model} round {pair + 1}: curvelab {cw:6.2f} s {cm:6.0f} MB | compas_slicer "
                f"{pw:6.2f} s {pm:6.0f} MB | wall ratio {cw / pw:.2f}, memory ratio {cm / pm:.2f}"
                f", CPU {cc:.1f} s vs {pc:.1f} s (ratio {cc / pc:.2f})"
                + (
                    f" | baseline {bw:6.2f} s {bm:6.0f} MB CPU {bc:.1f} s (ratios {bw / pw:.2f}, "
                    f"{bm / pm:.2f}, CPU {bc / pc:.2f}; curvelab / baseline wall {cw / bw:.2f}, "
                    f"CPU {cc / bc:.2f})"
                    if base is not None
                    else ""
                )
            )
            if base is not None:
                print(_stage_line("baseline", bres))
            print(_stage_line("curvelab", cres))
            if pres:
                print(
                    f"  compas_slicer: {pres.get('n_isocurve_levels')} levels, "
                    f"{pres.get('n_printpoints')} points, below height "
                    f"{pres.get('field_below_height_frac', nan):.2%}; stages "
                    + ", ".join(f"{k} {v:.2f}" for k, v in pres["times_s"].items())
                )
        med = [statistics.median(r[i] for r in rows) for i in range(9)]
        ratio = [statistics.median(r[i] / r[j] for r in rows) for i, j in ((0, 2), (1, 3), (6, 7))]
        print(
            f"{model} median over {a.pairs}: curvelab {med[0]:.2f} s {med[1]:.0f} MB, "
            f"compas_slicer {med[2]:.2f} s {med[3]:.0f} MB; median of the round ratios: wall "
            f"{ratio[0]:.2f}, memory {ratio[1]:.2f}, CPU {ratio[2]:.2f} ({med[6]:.1f} s vs "
            f"{med[7]:.1f} s)"
            + (
                f"; baseline {med[4]:.2f} s {med[5]:.0f} MB, wall ratio "
                f"{statistics.median(r[4] / r[2] for r in rows):.2f}, memory ratio "
                f"{statistics.median(r[5] / r[3] for r in rows):.2f}, CPU ratio "
                f"{statistics.median(r[8] / r[7] for r in rows):.2f}; curvelab / baseline: wall "
                f"{statistics.median(r[0] / r[4] for r in rows):.2f}, CPU "
                f"{statistics.median(r[6] / r[8] for r in rows):.2f}"
                if base is not None
                else ""
            )
        )


if __name__ == "__main__":
    main()
