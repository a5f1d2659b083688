"""The whole job in one folder: model -> layers -> metrics -> toolpath -> G-code / UR5 plan.

``curvelab plan`` calls :func:`run_job`. Every stage runs through :mod:`curvelab.pipeline` and
writes its own folder format (:mod:`curvelab.folders`) into the job folder::

    run/            the run folder (model, field, layers)
    metrics.json    totals and per-layer rows of the manufacturability metrics
    toolpath/       the toolpath folder
    print.gcode     5-axis table-table G-code (with ``gcode``)
    robot/          the UR5 plan folder (with ``robot``)
    layers.png      the layer stack; toolpath.png the toolpath (when viz is installed)
    report.md       the key numbers and the pictures
    job.json        {"kind": "job", "format": 1, "stages": {stage: key}, ...}

A stage's key is a hash of everything it depends on (the model file's bytes, the parameters, the
key of the stage before). Run again into the same folder, a stage whose key has not changed is
copied from the old folder instead of recomputed; the new folder replaces the old one only when
every stage succeeded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from curvelab.errors import InputError
from curvelab.folders._common import markdown_table, read_summary, stamp, to_json

__all__ = ["KIND", "FORMAT", "JobSpec", "run_job", "report_markdown"]

log = logging.getLogger(__name__)

KIND = "job"
FORMAT = 1
STAGES = ("run", "metrics", "toolpath", "gcode", "robot", "pictures")
_OUTPUTS = {
    "run": "run",
    "metrics": "metrics.json",
    "toolpath": "toolpath",
    "gcode": ("print.gcode", "gcode.json"),
    "robot": "robot",
    "pictures": ("layers.png", "toolpath.png"),
}


@dataclass(frozen=True, kw_only=True)
class JobSpec:
    """What to compute. ``slice``, ``metrics``, ``toolpath`` are the stages' parameter objects
    (:class:`~curvelab.pipeline.SliceParams`, :class:`~curvelab.metrics.MetricParams`,
    :class:`~curvelab.toolpath.ToolpathParams`); ``profile`` a
    :class:`~curvelab.machine.profile.MachineProfile` for G-code (None: no G-code) and ``gcode``
    the options of :func:`curvelab.pipeline.gcode_program`; ``cell`` a cell file path or None
    for the default cell, used when ``robot``."""

    model: str
    up: object = "+z"
    scale: float = 1.0
    target_tets: int | None = None
    mesher: str = "tetgen"
    slice: object = None
    rbf: object = None  # OptimizeParams when slice.method == "rbf" (set by the caller)
    metrics: object = None
    toolpath: object = None
    nozzle: object = None
    orient: str = "fixed"
    collision: bool = True
    profile: object = None  # MachineProfile: write G-code (None: none)
    gcode: dict = field(default_factory=dict)  # options of pipeline.gcode_program
    robot: bool = False
    cell: str | None = None
    pictures: bool = True
    workers: int = 1

    def __post_init__(self):  # refused before any stage runs, not when the metrics start
        from curvelab.executors import check_workers

        check_workers(self.workers)


@dataclass
class _State:
    """What the stages hand on (loaded lazily when a stage was reused)."""

    tmp: Path
    spec: JobSpec
    progress: object
    timings: dict = field(default_factory=dict)
    reused: list = field(default_factory=list)
    numbers: dict = field(default_factory=dict)
    _run: object = None
    _toolpath: object = None

    def run(self):
        if self._run is None:
            from curvelab.folders.run import read_run

            self._run = read_run(self.tmp / "run")
        return self._run

    def toolpath(self):
        if self._toolpath is None:
            from curvelab.folders.toolpath import read_toolpath

            self._toolpath = read_toolpath(self.tmp / "toolpath")
        return self._toolpath


# ----------------------------------------------------------------------------------------------
# Keys


def _describe(obj):
    if obj is None or isinstance(obj, str | int | float | bool):
        return obj
    if dataclasses.is_dataclass(obj):
        return {f.name: _describe(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [_describe(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _describe(v) for k, v in obj.items()}
    return repr(obj)


def _file_hash(path) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", str(path)) from None
    return h.hexdigest()


def _key(*parts) -> str:
    text = json.dumps([_describe(p) for p in parts], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def stage_keys(spec: JobSpec) -> dict[str, str]:
    """The key of every stage the spec asks for (a stage not asked for has none)."""
    from curvelab import __version__

    keys = {}
    keys["run"] = _key(
        __version__, _file_hash(spec.model), spec.up, spec.scale, spec.target_tets, spec.mesher,
        spec.slice, spec.rbf,
    )  # fmt: skip
    if spec.metrics is not None:
        keys["metrics"] = _key(keys["run"], spec.metrics)
    keys["toolpath"] = _key(
        keys["run"], spec.toolpath, spec.nozzle, spec.orient, spec.collision, _CONTOUR_MESH
    )
    if spec.profile is not None:
        keys["gcode"] = _key(keys["toolpath"], spec.profile, spec.gcode)
    if spec.robot:
        cell = None if spec.cell is None else _file_hash(spec.cell)
        keys["robot"] = _key(keys["toolpath"], cell, spec.gcode.get("allow_collisions", False))
    if spec.pictures:
        keys["pictures"] = _key(keys["run"], keys["toolpath"])
    return keys


def _old_keys(out: Path) -> dict:
    if not (out / "job.json").is_file():
        return {}
    try:
        data = read_summary(out / "job.json", KIND, FORMAT, what="job folder")
    except InputError:
        return {}
    stages = data.get("stages")
    return stages if isinstance(stages, dict) else {}


def _reuse(out: Path, tmp: Path, stage: str) -> bool:
    names = _OUTPUTS[stage]
    names = names if isinstance(names, tuple) else (names,)
    if stage != "pictures" and not all((out / n).exists() for n in names):
        return False
    for n in names:
        src = out / n
        if src.is_dir():
            shutil.copytree(src, tmp / n)
        elif src.is_file():
            shutil.copy2(src, tmp / n)
    return True


# ----------------------------------------------------------------------------------------------
# Stages


def _stage_run(st: _State) -> None:
    from curvelab import pipeline
    from curvelab.folders.run import write_run
    from curvelab.outputs import mark

    spec = st.spec
    t0 = time.perf_counter()
    mesh = pipeline.load_model(
        spec.model, up=spec.up, scale=spec.scale, target_tets=spec.target_tets, mesher=spec.mesher
    )
    load_s = time.perf_counter() - t0
    sp = spec.slice or pipeline.SliceParams()
    extra = None
    if sp.method == "rbf":
        result, extra = _rbf_slice(mesh, sp, spec, st.progress)
    else:
        result = pipeline.slice_model(mesh, sp, progress=st.progress)
    result.timings["load_s"] = load_s
    (st.tmp / "run").mkdir()
    write_run(st.tmp / "run", result, model_path=spec.model, extra=extra)
    mark(st.tmp / "run", "run")


def _rbf_slice(mesh, sp, spec: JobSpec, progress):
    """An optimised RBF field (§3.1), sliced: ``(SliceResult, summary extra)``."""
    from curvelab import pipeline

    opt = spec.rbf or pipeline.rbf_params(sp)
    t0 = time.perf_counter()
    design, fld, res = pipeline.rbf_field(
        mesh, opt, metric_params=spec.metrics, workers=spec.workers
    )
    opt_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    layers = pipeline.layers_of(mesh, fld, sp.layer_height, max_layers=sp.max_layers)
    result = pipeline.SliceResult(
        mesh=mesh,
        field=fld,
        layers=layers,
        params=sp,
        timings={"optimize_s": opt_s, "layers_s": time.perf_counter() - t0},
    )
    return result, {"rbf_design": design.to_dict() if hasattr(design, "to_dict") else None}


def _stage_metrics(st: _State) -> None:
    from curvelab import pipeline
    from curvelab.io import atomic_write

    run = st.run()
    m = pipeline.evaluate_metrics(
        run.mesh, run.field, run.layers(), st.spec.metrics, workers=st.spec.workers
    )
    data = {**stamp("metrics", 1), "totals": m.totals(), "layers": m.to_rows()}
    atomic_write(st.tmp / "metrics.json", json.dumps(data, indent=1, default=to_json))


#: How the toolpath stage triangulates the layers it contours (``plan_toolpath``'s
#: ``contour_mesh``; in its key, so a folder contoured another way is not reused). "split":
#: contours as close to the layer's own or closer than a remesh's, at half the cost.
_CONTOUR_MESH = "split"


def _stage_toolpath(st: _State) -> None:
    from curvelab import pipeline
    from curvelab.folders.toolpath import summary_of, write_toolpath_dir
    from curvelab.outputs import mark

    run = st.run()
    spec = st.spec
    result = pipeline.plan_toolpath(
        run.mesh,
        run.layers(),
        spec.toolpath,
        nozzle=spec.nozzle,
        orient=spec.orient,
        collision=spec.collision,
        contour_mesh=_CONTOUR_MESH,
        workers=spec.workers,
        progress=st.progress,
    )
    st._toolpath = result.toolpath
    folder = st.tmp / "toolpath"
    folder.mkdir()
    write_toolpath_dir(folder, result, summary_of(result, run.mesh, run=st.tmp / "run"))
    mark(folder, "toolpath")


def _stage_gcode(st: _State) -> None:
    from curvelab import pipeline
    from curvelab.io import atomic_write

    run, tp = st.run(), st.toolpath()
    ts = _toolpath_summary(st)
    params, coll = ts.get("params", {}), ts.get("collision") or {}
    text, summary = pipeline.gcode_program(
        tp,
        run.mesh,
        st.spec.profile,
        speeds=(float(params.get("print_speed", 20.0)), float(params.get("travel_speed", 60.0))),
        floor=float((run.mesh.V @ run.mesh.up).min()),
        collisions=int(coll.get("hits", 0) or 0),
        header=f"curvelab plan {Path(st.spec.model).name}",
        **st.spec.gcode,
    )
    atomic_write(st.tmp / "print.gcode", text)
    atomic_write(st.tmp / "gcode.json", json.dumps(summary, indent=1, default=to_json))


def _stage_robot(st: _State) -> None:
    from curvelab.folders.plan import write_plan_files
    from curvelab.machine.cell import load_cell
    from curvelab.machine.planning import plan_robot
    from curvelab.outputs import mark

    run, tp = st.run(), st.toolpath()
    allow = bool(st.spec.gcode.get("allow_collisions", False))  # plan --allow-collisions
    plan = plan_robot(
        tp, load_cell(st.spec.cell), up=run.mesh.up, allow_collisions=allow, progress=st.progress
    )
    folder = st.tmp / "robot"
    folder.mkdir()
    write_plan_files(folder, plan)
    mark(folder, "plan")


def _stage_pictures(st: _State) -> None:
    try:
        import pyvista  # noqa: F401
    except ImportError:  # the viz extra is not installed: the report goes without pictures
        log.warning("pyvista not installed: report.md without pictures (pip install curvelab[viz])")
        return
    from curvelab import viz

    viz.render_run(st.tmp / "run", st.tmp / "layers.png")
    viz.render_preview(st.tmp / "toolpath", st.tmp / "toolpath.png")


_RUNNERS = {
    "run": _stage_run,
    "metrics": _stage_metrics,
    "toolpath": _stage_toolpath,
    "gcode": _stage_gcode,
    "robot": _stage_robot,
    "pictures": _stage_pictures,
}


# ----------------------------------------------------------------------------------------------
# The job


def _toolpath_summary(st: _State) -> dict:
    from curvelab.folders.toolpath import read_toolpath_summary

    return read_toolpath_summary(st.tmp / "toolpath")


def _numbers(tmp: Path) -> dict:
    """The report's key numbers, read back from what the stages wrote."""
    run = json.loads((tmp / "run" / "summary.json").read_text())
    out = {
        "model": run["model"].get("source"),
        "tets": run["model"].get("tets"),
        "method": run.get("method"),
        "layer_height_mm": run["params"].get("layer_height"),
        "layers": run["layers"]["count"],
    }
    if (tmp / "metrics.json").is_file():
        tot = json.loads((tmp / "metrics.json").read_text())["totals"]
        out |= {k: tot[k] for k in ("V_O", "V_U", "VE_mm3", "S_E", "n_thickness_violations")}
    if not (tmp / "toolpath" / "summary.json").is_file():  # the job stopped before it
        return out
    tp = json.loads((tmp / "toolpath" / "summary.json").read_text())
    coll = tp.get("collision")
    out |= {
        "toolpath_points": tp["points"],
        "alpha": tp["alpha"],
        "beta": tp["beta"],
        "overhang_violations": tp["overhang"]["violations"],
        "collision_points": None if coll is None else coll.get("hits"),
        "print_time_h": tp["print_time"]["total_s"] / 3600.0,
        "filament_mm": tp["extrusion_mm"],
    }
    if (tmp / "gcode.json").is_file():
        g = json.loads((tmp / "gcode.json").read_text())
        out["gcode_lines"] = g.get("lines")
        out["gcode_worst_tip_deviation_mm"] = g.get("worst_tip_deviation_mm")
        if out.get("collision_points"):  # only with --allow-collisions: say so in the report
            out["gcode_written_despite_collisions"] = out["collision_points"]
    rep = tmp / "robot" / "report.json"
    if rep.is_file():
        r = json.loads(rep.read_text())
        out["robot_valid"] = r.get("valid")
        out["robot_duration_h"] = (r.get("duration_s") or 0.0) / 3600.0
    return out


def report_markdown(numbers: dict, *, reused: list, timings: dict, pictures: list) -> str:
    """``report.md``: the key numbers, which stages were reused, and the pictures."""

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "not checked" if v is None else str(v)

    rows = [[k, fmt(v)] for k, v in numbers.items() if k != "model"]
    lines = [
        f"# curvelab plan: {numbers.get('model')}",
        "",
        markdown_table(["quantity", "value"], rows),
    ]
    lines += ["Stages reused from the previous run: " + (", ".join(reused) or "none") + ".", ""]
    lines += [markdown_table(["stage", "seconds"], [[k, f"{v:.2f}"] for k, v in timings.items()])]
    lines += [f"![{pic}]({pic})\n" for pic in pictures]
    return "\n".join(lines)


def run_job(spec: JobSpec, out, *, overwrite: bool = False, progress=None, on_stage=None) -> dict:
    """Run every stage the spec asks for into the job folder ``out``; return the report numbers.

    ``on_stage(name, status, seconds)`` is called after each stage (status ``"done"`` or
    ``"reused"``), for a progress line per stage.
    """
    from curvelab.io import atomic_write
    from curvelab.outputs import atomic_dir, check_output_path

    out = check_output_path(out)
    keys = stage_keys(spec)
    old = _old_keys(out) if out.is_dir() else {}
    failed = None  # (stage, exception) of a stage that stopped after earlier ones finished
    with atomic_dir(out, kind=KIND, inputs=[spec.model, spec.cell], overwrite=overwrite) as tmp:
        st = _State(tmp=tmp, spec=spec, progress=progress)
        done = []
        for stage in STAGES:
            if stage not in keys:
                continue
            t0 = time.perf_counter()
            if old.get(stage) == keys[stage] and _reuse(out, tmp, stage):
                st.reused.append(stage)
                status = "reused"
            else:
                try:
                    _RUNNERS[stage](st)
                except (InputError, KeyboardInterrupt) as exc:
                    if not done:
                        raise
                    # Keep the finished stages (a toolpath can take minutes): the folder is
                    # written with them alone, and the next run with the same spec reuses them.
                    _drop_outputs(tmp, stage)
                    failed = (stage, exc)
                    break
                status = "done"
            done.append(stage)
            st.timings[stage] = time.perf_counter() - t0
            if on_stage is not None:
                on_stage(stage, status, st.timings[stage])
        numbers = _numbers(tmp)
        if failed is not None:
            numbers["stopped_at"] = f"{failed[0]}: {_reason(failed[1])}"
        pictures = [p for p in ("layers.png", "toolpath.png") if (tmp / p).is_file()]
        atomic_write(
            tmp / "report.md",
            report_markdown(numbers, reused=st.reused, timings=st.timings, pictures=pictures),
        )
        stages = {s: keys[s] for s in done}
        job = {**stamp(KIND, FORMAT), "model": str(Path(spec.model).resolve()), "stages": stages}
        job |= {"spec": _describe(spec), "numbers": numbers, "reused": st.reused}
        atomic_write(tmp / "job.json", json.dumps(job, indent=2, default=to_json))
    if failed is not None:
        stage, exc = failed
        if isinstance(exc, KeyboardInterrupt):
            raise exc
        kept = ", ".join(s for s in STAGES if s in stages)
        raise InputError(
            f"{exc} (stage {stage}; {out} keeps {kept}, which the same plan reuses)"
        ) from None
    return numbers


def _reason(exc: BaseException) -> str:
    return "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)


def _drop_outputs(tmp: Path, stage: str) -> None:
    """Remove what a stopped stage left half-written in the job's temporary folder."""
    names = _OUTPUTS[stage]
    for name in (names,) if isinstance(names, str) else names:
        p = tmp / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
