"""Checkpoints (curvelab.checkpoint): exact round trip, a schema check that turns every crafted
or corrupt file into one line, pickles refused and never executed, refused resumes and
refused replacements that leave nothing behind."""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import box_mesh
from curvelab.checkpoint import VERSION, Checkpoint, load_checkpoint, save_checkpoint
from curvelab.design import Evaluator, OptimizeParams
from curvelab.errors import InputError
from curvelab.estimate import Scores
from curvelab.optimize import optimize, run_key
from curvelab.tetmesh import TetMesh

SMALL = dict(nb=(2, 3), pop_size=6, n_gen=2, seed=1)


def _state(n_var=5) -> Checkpoint:
    rng = np.random.default_rng(0)
    X = rng.uniform(size=(4, n_var))
    scores = [
        Scores(VE=1.5, VU=2.25, VO=3.0, SE=1.0, n_layers=12, thickness_violation=0.01),
        Scores.rejected("estimate"),
        Scores(VE=0.1, VU=7.0, VO=0.0, SE=0.0, n_layers=9, thickness_violation=0.0, source="full"),
        Scores.rejected("custom"),
    ]
    history = [
        {"gen": 1, "evals": 2, "best_VE": math.inf, "best_VU": math.inf, "feasible": 0, "s": 0.5,
         "rej_V_O": 0.5, "rej_thickness": 0.0, "rej_layers": 0.0, "rej_failed": 0.5},
        {"gen": 2, "evals": 4, "best_VE": 1.5, "best_VU": 2.25, "feasible": 1, "s": 1.25,
         "rej_V_O": 0.0, "rej_thickness": 0.5, "rej_layers": 0.0, "rej_failed": 0.0},
    ]  # fmt: skip
    fine = [
        (rng.uniform(size=n_var), Scores(VE=2.0, VU=3.0, VO=1.0, SE=0.0, n_layers=12,
                                         thickness_violation=0.0, source="sliced",
                                         n_thickness_violations=17.0)),
        (rng.uniform(size=n_var), Scores(VE=1.5, VU=2.5, VO=1.0, SE=2.0, n_layers=12,
                                         thickness_violation=0.0, source="full",
                                         n_thickness_violations=9.0)),
        (rng.uniform(size=n_var), Scores.rejected("full")),
    ]  # fmt: skip
    fine_history = [{"gen": 1, "full_evals": 1, "sliced_evals": 1, "best_total": 1.9,
                     "best_VE": 1.5, "best_VU": 2.5, "sigma": 0.1, "s": 3.5}]  # fmt: skip
    return Checkpoint(
        key="ab" * 20,
        X0=rng.uniform(size=(3, n_var)),
        archive={x.tobytes(): s for x, s in zip(X, scores, strict=True)},
        history=history,
        fine=fine,
        fine_key="cd" * 20,
        fine_history=fine_history,
    )


def _same_scores(a: Scores, b: Scores) -> bool:
    da, db = a.as_dict(), b.as_dict()
    return all(
        (isinstance(da[k], float) and math.isnan(da[k]) and math.isnan(db[k])) or da[k] == db[k]
        for k in da
    )


def test_round_trip_is_exact(tmp_path):
    st = _state()
    path = save_checkpoint(tmp_path / "c.npz", st)
    back = load_checkpoint(path)
    assert back.key == st.key and back.history == st.history
    np.testing.assert_array_equal(back.X0, st.X0)
    assert list(back.archive) == list(st.archive)  # same vectors, same (evaluation) order
    for k in st.archive:
        assert _same_scores(back.archive[k], st.archive[k])
    assert isinstance(back.archive[next(iter(back.archive))].n_layers, int)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz"]  # no temporary file left
    # the fine archive (sliced and full scores after the GA) in order, n_thickness_violations kept
    assert back.fine_key == st.fine_key and back.fine_history == st.fine_history
    assert len(back.fine) == len(st.fine)
    for (xa, sa), (xb, sb) in zip(back.fine, st.fine, strict=True):
        np.testing.assert_array_equal(xa, xb)
        assert _same_scores(sa, sb)
    assert back.fine[0][1].n_thickness_violations == 17.0


def test_version_3_files_are_read_with_an_empty_fine_archive(tmp_path):
    a = _arrays(_state())
    meta = json.loads(a["meta"].tobytes())
    for k in ("fine_key", "fine_sources", "fine_history"):
        meta.pop(k)
    meta["version"] = 3
    a = {k: v for k, v in a.items() if not k.startswith("fine_")}
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **a)
    path = tmp_path / "v3.npz"
    path.write_bytes(buf.getvalue())
    back = load_checkpoint(path)
    assert back.fine == [] and back.fine_key == "" and len(back.archive) == 4


class _Payload:
    """Unpickling this creates ``target`` (what a malicious checkpoint would do)."""

    def __init__(self, target: Path):
        self.target = str(target)

    def __reduce__(self):
        return (Path.touch, (Path(self.target),))


def test_a_crafted_pickle_is_refused_and_not_executed(tmp_path):
    target = tmp_path / "pwned"
    path = tmp_path / "c.npz"
    path.write_bytes(pickle.dumps({"version": 1, "x": _Payload(target)}))
    with pytest.raises(InputError, match=r"unreadable \(pickled data refused\)") as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value)
    assert not target.exists()
    # an object array inside an otherwise valid NPZ is refused as well
    arrays = {
        "meta": np.frombuffer(b"{}", np.uint8),
        "X0": np.array([_Payload(target)], dtype=object),
        "archive_X": np.zeros((0, 1)),
        "archive_scores": np.zeros((0, 6)),
    }
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())
    with pytest.raises(InputError, match="unreadable"):
        load_checkpoint(path)
    assert not target.exists()


def _arrays(st: Checkpoint) -> dict:
    from curvelab.checkpoint import _to_arrays

    return _to_arrays(st)


def _with_meta(**change) -> dict:
    a = _arrays(_state())
    meta = json.loads(a["meta"].tobytes())
    meta.update(change)
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    return a


def _corrupt_cases():
    good = _arrays(_state())
    rows = _state().history
    return {
        "missing member": ({k: v for k, v in good.items() if k != "X0"}, "members"),
        "extra member": ({**good, "code": np.zeros(1)}, "members"),
        "int X0": ({**good, "X0": good["X0"].astype(np.int64)}, "X0 must be float64"),
        "1-d archive": ({**good, "archive_X": good["archive_X"].ravel()}, "archive_X must be"),
        "scores shape": ({**good, "archive_scores": good["archive_scores"][:, :5]}, "(4, 6)"),
        "n_var mismatch": ({**good, "X0": good["X0"][:, :4]}, "disagree"),
        "NaN gene": ({**good, "X0": good["X0"] * np.nan}, "must be finite"),
        "meta not JSON": ({**good, "meta": np.frombuffer(b"\xff{", np.uint8)}, "UTF-8 JSON"),
        "meta a list": ({**good, "meta": np.frombuffer(b"[1]", np.uint8)}, "not a curvelab"),
        "version 1": (_with_meta(version=1), f"this curvelab reads {VERSION}"),
        "key not hex": (_with_meta(key="../../etc"), "key must be a hex string"),
        "history keys": (_with_meta(history=[{"gen": 1}]), "history must be rows"),
        "history bool": (_with_meta(history=[{**rows[0], "evals": True}]), "history must be"),
        "history gens": (_with_meta(history=[rows[1]]), "generations must run 1..1"),
        "sources count": (_with_meta(sources=["estimate"]), "sources must list 4"),
        "sources type": (_with_meta(sources=[1, 2, 3, 4]), "short strings"),
        "n_layers 2.5": (
            {**good, "archive_scores": good["archive_scores"] + [0, 0, 0, 0, 0.5, 0]},
            "n_layers must be integers",
        ),
        "v4 without fine": (
            {k: v for k, v in good.items() if not k.startswith("fine_")},
            "version 4 with",
        ),
        "fine scores shape": ({**good, "fine_scores": good["fine_scores"][:, :6]}, "disagree"),
        "fine NaN gene": ({**good, "fine_X": good["fine_X"] * np.nan}, "must be finite"),
        "fine sources count": (_with_meta(fine_sources=["full"]), "fine_sources must list 3"),
        "fine sources name": (
            _with_meta(fine_sources=["full", "full", "estimate"]),
            "'sliced' or 'full'",
        ),
        "fine key": (_with_meta(fine_key="zz"), "fine_key must be a hex"),
        "fine history": (_with_meta(fine_history=[{"gen": 1}]), "fine_history must be rows"),
    }


@pytest.mark.parametrize("case", list(_corrupt_cases()))
def test_every_schema_violation_is_one_line(tmp_path, case):
    arrays, msg = _corrupt_cases()[case]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path = tmp_path / "c.npz"
    path.write_bytes(buf.getvalue())
    with pytest.raises(InputError, match=msg) as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


@pytest.mark.parametrize(
    "content",
    [b"", b"not a checkpoint", os.urandom(300), b"PK\x03\x04" + os.urandom(200), "npy", "trunc"],
    ids=["empty", "text", "random", "zip-header", "npy", "truncated"],
)
def test_unreadable_files_are_one_line(tmp_path, content):
    path = tmp_path / "c.npz"
    if content == "npy":
        np.save(path.with_suffix(".npy"), np.zeros(3))
        path.with_suffix(".npy").rename(path)
    elif content == "trunc":
        save_checkpoint(path, _state())
        path.write_bytes(path.read_bytes()[:-40])
    else:
        path.write_bytes(content)
    with pytest.raises(InputError, match="checkpoint") as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value)


def test_zip_of_wrong_members_is_refused(tmp_path):
    path = tmp_path / "c.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(InputError, match="not a curvelab optimisation checkpoint"):
        load_checkpoint(path)


# -- through the optimiser and the command line --------------------------------------------


@pytest.fixture(scope="module")
def part():
    V, T = box_mesh(5, 5, 5, size=(10.0, 10.0, 10.0), jitter=0.2)
    return TetMesh(V=V, T=T, source="box")


def test_resume_from_another_path_writes_only_after_a_new_generation(part, tmp_path):
    ev = Evaluator(part, OptimizeParams(**SMALL))
    done = tmp_path / "done.npz"
    first = optimize(ev, checkpoint=done, progress=False)
    assert load_checkpoint(done).key == run_key(ev)
    new = tmp_path / "new.npz"
    again = optimize(ev, checkpoint=new, resume=done, progress=False)  # nothing left to run
    assert not new.exists()
    np.testing.assert_array_equal(again.X, first.X)
    more = Evaluator(part, OptimizeParams(**{**SMALL, "n_gen": 3}))
    longer = optimize(more, checkpoint=new, resume=done, progress=False)
    assert len(load_checkpoint(new).history) == 3 == len(longer.history)


def _write_model(part, tmp_path) -> Path:
    from curvelab.io import write_tet

    model = tmp_path / "part.tet"
    write_tet(model, part.V, part.T)
    return model


def _argv(model, out, *extra):
    return ["optimize", str(model), "--nb", "2-3", "--pop", "6", "--gens", "1", "--rerank", "0",
            "--full-evals", "0", "--layer-height", "0.8", "--out", str(out), *extra]  # fmt: skip


def _listing(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_cli_resume_with_a_crafted_pickle_is_refused_not_executed(part, tmp_path, capsys):
    from curvelab.cli import main

    model = _write_model(part, tmp_path)
    target = tmp_path / "pwned"
    (tmp_path / ".run.checkpoint.npz").write_bytes(pickle.dumps(_Payload(target)))
    assert main(_argv(model, tmp_path / "run", "--resume")) == 2
    err = capsys.readouterr().err
    assert "unreadable (pickled data refused)" in err and err.count("\n") == 1
    assert not target.exists()


def test_cli_refused_resume_and_refused_replacement_leave_nothing(part, tmp_path, capsys):
    from curvelab.cli import main

    model = _write_model(part, tmp_path)
    out = tmp_path / "run"
    assert main(_argv(model, out)) == 0
    assert (out / "checkpoint.npz").is_file() and not (tmp_path / ".run.checkpoint.npz").exists()
    before = _listing(tmp_path)
    # --resume with other parameters: refused, and no .run.checkpoint* appears
    assert main(_argv(model, out, "--resume", "--seed", "9")) == 2
    assert "another model or other parameters" in capsys.readouterr().err
    assert _listing(tmp_path) == before
    # a folder curvelab did not write: refused before any work, nothing created or removed
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    before = _listing(tmp_path)
    assert main(_argv(model, mine)) == 2
    assert "was not written by curvelab" in capsys.readouterr().err
    assert _listing(tmp_path) == before
    # an output below a missing folder that cannot be made: the parents made are removed too
    assert main(_argv(model, mine / "notes.txt" / "x")) == 2
    assert _listing(tmp_path) == before
    # a pickle checkpoint of an older curvelab is named, not read
    (out / "checkpoint.npz").unlink()
    (out / "checkpoint.pkl").write_bytes(pickle.dumps({"version": 1}))
    assert main(_argv(model, out, "--resume")) == 2
    assert "pickle checkpoint of an older curvelab" in capsys.readouterr().err


def test_cli_kill_9_then_resume_gives_the_uninterrupted_files(part, tmp_path):
    """SIGKILL mid-run, then ``--resume``: the Pareto set, every evaluation and the chosen design
    are byte-identical to an uninterrupted run's."""
    import subprocess
    import sys
    import time

    from curvelab.cli import main

    model = _write_model(part, tmp_path)
    gens = ["--gens", "25"]
    assert main(_argv(model, tmp_path / "whole", *gens)) == 0
    out = tmp_path / "cut"
    ckpt = tmp_path / ".cut.checkpoint.npz"
    argv = [sys.executable, "-m", "curvelab", *_argv(model, out, *gens)]
    proc = subprocess.Popen(argv, cwd=tmp_path, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if ckpt.exists() and len(load_checkpoint(ckpt).history) >= 2:
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    if out.exists():  # the machine was too fast to catch it mid-run
        pytest.skip("the run finished before it could be killed")
    done = len(load_checkpoint(ckpt).history)
    assert 2 <= done < 25
    assert main(_argv(model, out, *gens, "--resume")) == 0
    for name in ("pareto.csv", "evaluations.csv", "design.json"):
        assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    assert not ckpt.exists()
