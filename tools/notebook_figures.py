"""Run each stage notebook and save its main figure as ``out/figures/<notebook>.png``.

The notebooks are executed with nbclient in their own folder (so their relative model paths
work) with the static pyvista backend (``CURVELAB_NOTEBOOK_BACKEND=static``) and matplotlib's
inline backend; the image of the cell tagged ``figure`` (see tools/make_notebooks.py) is
written out, or the last image of the notebook when none is tagged. Nothing in the notebooks is
changed on disk.

    .venv/bin/python tools/make_notebooks.py            # if the cells changed
    .venv/bin/python tools/notebook_figures.py          # all notebooks
    .venv/bin/python tools/notebook_figures.py 03_rbf_weight_field --out /tmp/figs
"""

from __future__ import annotations

import argparse
import base64
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


def _images(cell):
    for out in cell.get("outputs", []):
        data = out.get("data", {})
        if "image/png" in data:
            yield data["image/png"]


def main_figure(nb) -> bytes | None:
    """PNG bytes of the tagged ``figure`` cell's last image (else the notebook's last image)."""
    tagged = [c for c in nb.cells if "figure" in c.get("metadata", {}).get("tags", [])]
    pool = tagged or [c for c in nb.cells if c.cell_type == "code"]
    found = [img for c in pool for img in _images(c)]
    if not found:
        return None
    img = found[-1]
    return base64.b64decode(img if isinstance(img, str) else "".join(img))


def run_notebook(path: Path, timeout: int) -> tuple[object, float]:
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    t = time.perf_counter()
    NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    ).execute()
    return nb, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="notebook names (default: all), e.g. 04_layers")
    ap.add_argument("--out", default=str(ROOT / "out" / "figures"), help="folder for the PNGs")
    ap.add_argument("--timeout", type=int, default=900, help="seconds per cell")
    ap.add_argument("--notebooks", default=str(NOTEBOOKS), help="folder of the notebooks")
    args = ap.parse_args(argv)
    os.environ["CURVELAB_NOTEBOOK_BACKEND"] = "static"
    # the kernel's own inline backend, so that matplotlib figures become image outputs
    os.environ.pop("MPLBACKEND", None)
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    paths = sorted(Path(args.notebooks).glob("*.ipynb"))
    if args.names:
        want = {n.removesuffix(".ipynb") for n in args.names}
        paths = [p for p in paths if p.stem in want]
        missing = want - {p.stem for p in paths}
        if missing:
            ap.error(f"no such notebooks: {', '.join(sorted(missing))}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for path in paths:
        try:
            nb, seconds = run_notebook(path, args.timeout)
        except Exception as exc:  # noqa: BLE001 — report and go on with the next notebook
            failed += 1
            print(f"{path.stem}: FAILED ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})")
            continue
        png = main_figure(nb)
        if png is None:
            failed += 1
            print(f"{path.stem}: ran in {seconds:.1f} s but shows no image")
            continue
        target = out / f"{path.stem}.png"
        target.write_bytes(png)
        print(f"{path.stem}: {seconds:.1f} s -> {target}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
