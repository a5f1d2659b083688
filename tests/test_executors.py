"""Executors (curvelab.executors): the same results everywhere, one evaluator per worker, and
workers that die with their parent (a real ``kill -9`` of ``curvelab optimize --workers 2``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import box_mesh
from curvelab.design import Evaluator, OptimizeParams
from curvelab.errors import InputError
from curvelab.executors import (
    ProcessExecutor,
    SerialExecutor,
    blas_threads,
    guided_chunks,
    make_executor,
)
from curvelab.tetmesh import TetMesh

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(nb=(2, 4), pop_size=8, n_gen=2, seed=3)


@pytest.fixture(scope="module")
def ev():
    V, T = box_mesh(5, 5, 5, size=(10.0, 10.0, 10.0), jitter=0.2)
    return Evaluator(TetMesh(V=V, T=T, source="box"), OptimizeParams(**SMALL))


class CountingSpec:
    """An EvaluatorSpec that appends a line to ``log`` each time a worker builds from it."""

    def __init__(self, spec, log: Path):
        self.spec, self.log = spec, str(log)

    def build(self):
        with open(self.log, "a") as f:
            f.write(f"{os.getpid()}\n")
        return self.spec.build()


def test_process_pool_builds_one_evaluator_per_worker_and_matches_serial(ev, tmp_path):
    rng = np.random.default_rng(0)
    batches = [rng.uniform(ev.xl, ev.xu, size=(6, ev.n_var)) for _ in range(3)]
    serial = [SerialExecutor(ev).map(X) for X in batches]
    log = tmp_path / "builds.txt"
    with ProcessExecutor(CountingSpec(ev.spec(), log), 2) as ex:
        par = [ex.map(X) for X in batches]
    builds = log.read_text().split()
    assert len(builds) == 2 and len(set(builds)) == 2  # once per worker, not per call or task
    for a, b in zip(serial, par, strict=True):
        for (Fa, Ga, sa), (Fb, Gb, sb) in zip(a, b, strict=True):
            np.testing.assert_array_equal(Fa, Fb)
            np.testing.assert_array_equal(Ga, Gb)
            assert sa == sb


def test_one_pool_serves_the_ga_and_the_slow_objectives(ev, tmp_path):
    """``scores(X, objective)`` on the pool that ran the GA: the same workers and evaluators
    (built once each), the same Scores as in this process, rejected scores for a NaN vector."""
    rng = np.random.default_rng(1)
    X = rng.uniform(ev.xl, ev.xu, size=(3, ev.n_var))
    bad = X[:1].copy()
    bad[0, 1] = np.nan
    serial = SerialExecutor(ev).scores(np.vstack([X, bad]), "sliced")
    log = tmp_path / "builds.txt"
    with ProcessExecutor(CountingSpec(ev.spec(), log), 2) as ex:
        ex.map(X)
        pooled = ex.scores(np.vstack([X, bad]), "sliced")
    assert len(log.read_text().split()) == 2
    assert pooled[:3] == serial[:3] and all(s.source == "sliced" for s in pooled[:3])
    assert all(s.n_thickness_violations >= 0 for s in pooled[:3])
    assert not pooled[3].finite and not serial[3].finite
    with pytest.raises(InputError, match="objective: expected one of"):
        SerialExecutor(ev).scores(X[:1], "nonsense")


def _marked_objective(evaluator, fld):
    """An objective only the parent's own evaluator can have (a closure cannot be pickled)."""
    from curvelab.design import estimate_objective

    return replace(estimate_objective(evaluator, fld), SE=getattr(evaluator, "marker", 1.0))


def test_forked_workers_start_with_the_parents_evaluator(ev):
    """Forked workers use the parent's evaluator itself (an unpicklable objective and an
    attribute set after building travel with it) and give what this process gives: GA rows,
    the slow objectives, the decoded designs."""
    mine = Evaluator(ev.mesh, ev.params, base=ev.base,
                     objective=lambda e, f: _marked_objective(e, f))  # fmt: skip
    mine.marker = 17.0
    with pytest.raises(InputError, match="custom objective cannot be sent"):
        mine.spec()
    rng = np.random.default_rng(4)
    X = rng.uniform(mine.xl, mine.xu, size=(7, mine.n_var))
    with make_executor(mine, workers=2) as ex:
        assert isinstance(ex, ProcessExecutor) and ex.start == "fork"
        assert set(ex.pool.submit(blas_threads).result()) <= {1}  # one BLAS thread per worker
        job = ex.submit(X)
        par, sliced, designs = job.result(), ex.scores(X[:2], "sliced"), ex.designs(X)
    serial = SerialExecutor(mine)
    for (Fa, Ga, sa), (Fb, Gb, sb) in zip(serial.map(X), par, strict=True):
        np.testing.assert_array_equal(Fa, Fb)
        np.testing.assert_array_equal(Ga, Gb)
        assert sa == sb and (sb.SE == 17.0 or not sb.finite)
    assert sliced == serial.scores(X[:2], "sliced")
    for a, b in zip(serial.designs(X), designs, strict=True):
        np.testing.assert_array_equal(a.centres, b.centres)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.scale == b.scale


def test_dask_workers_build_at_start_and_match_serial(ev):
    """Through a cluster address: the evaluator is built when the executor starts (before any
    row is sent), chunks come back in row order, designs decode as in this process."""
    from distributed import LocalCluster

    from curvelab.executors import _WORKER, DaskExecutor

    X = np.random.default_rng(5).uniform(ev.xl, ev.xu, size=(9, ev.n_var))
    spec = ev.spec()
    _WORKER.pop(spec.key, None)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:  # fmt: skip
        with DaskExecutor(spec, cluster.scheduler_address) as ex:
            assert spec.key in _WORKER and ex.n == 2  # built at start, in this (in-process) worker
            par, designs = ex.submit(X).result(), ex.designs(X[:3])
    _WORKER.pop(spec.key, None)
    serial = SerialExecutor(ev)
    assert [r[2] for r in par] == [r[2] for r in serial.map(X)]
    for a, b in zip(serial.designs(X[:3]), designs, strict=True):
        np.testing.assert_array_equal(a.centres, b.centres)
        assert a.scale == b.scale


def test_guided_chunks_shrink_to_single_rows():
    assert [b - a for a, b in guided_chunks(40, 2)] == [10, 8, 6, 4, 3, 3, 2, 1, 1, 1, 1]
    assert guided_chunks(0, 2) == []
    for n, w in ((1, 4), (7, 3), (100, 2), (40, 1)):
        ch = guided_chunks(n, w)
        assert [a for a, _ in ch] == [0] + [b for _, b in ch[:-1]] and ch[-1][1] == n
        sizes = [b - a for a, b in ch]
        assert sizes == sorted(sizes, reverse=True) and all(k >= 1 for k in sizes)


def test_make_executor_checks_workers(ev):
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InputError, match="workers: expected an integer >= 1"):
            make_executor(ev, workers=bad)
    assert isinstance(make_executor(ev, workers=1), SerialExecutor)


def _children(pid: int) -> set[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.add(int(d.name))
    return out


def _alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _wait_gone(pids, seconds: float) -> set[int]:
    t = time.monotonic() + seconds
    while time.monotonic() < t:
        alive = {p for p in pids if _alive(p)}
        if not alive:
            return set()
        time.sleep(0.1)
    return {p for p in pids if _alive(p)}


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")


@needs_proc
def test_kill_9_of_optimize_leaves_no_worker_behind(tmp_path):
    """The CLI's workers are forked (no resource tracker then); none outlives ``kill -9``."""
    from curvelab.io import write_tet

    V, T = box_mesh(5, 5, 5, size=(10.0, 10.0, 10.0), jitter=0.2)
    model = tmp_path / "box.tet"
    write_tet(model, V, T)
    argv = [sys.executable, "-m", "curvelab", "optimize", str(model), "--nb", "2-3", "--pop",
            "8", "--gens", "1000", "--rerank", "0", "--layer-height", "0.8", "--workers", "2",
            "--out", str(tmp_path / "run")]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        kids: set[int] = set()
        deadline = time.monotonic() + 90
        ckpt = tmp_path / ".run.checkpoint.npz"
        # wait until the pool evaluates (a checkpoint exists) and both workers run
        while time.monotonic() < deadline and (len(kids) < 2 or not ckpt.exists()):
            assert proc.poll() is None, proc.stderr.read().decode()
            kids |= _children(proc.pid)
            time.sleep(0.1)
        assert len(kids) >= 2, f"expected two workers, saw {kids}"
    finally:
        proc.kill()  # SIGKILL: no handler, no atexit, no finally in the parent
        proc.wait()
    left = _wait_gone(kids, 5.0)
    for p in left:  # do not leave them to other tests
        os.kill(p, signal.SIGKILL)
    assert not left, f"processes outlived their killed parent: {sorted(left)}"


_PARENT = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", {child!r}])
print(child.pid, flush=True)
time.sleep(120)
"""
_CHILD = """
import os, time
from curvelab.executors import die_with_parent
die_with_parent(os.getppid(), prctl={prctl}, watch={watch})
print("armed", flush=True)
time.sleep(120)
"""


@needs_proc
@pytest.mark.parametrize("prctl, watch", [(True, False), (False, True)], ids=["prctl", "watch"])
def test_each_mechanism_alone_ends_the_child_with_its_parent(prctl, watch):
    child = textwrap.dedent(_CHILD.format(prctl=prctl, watch=watch))
    parent = subprocess.Popen(
        [sys.executable, "-c", _PARENT.format(child=child)], stdout=subprocess.PIPE, cwd=ROOT
    )
    try:
        pid = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == b"armed"
        assert _alive(pid)
    finally:
        parent.kill()
        parent.wait()
    left = _wait_gone({pid}, 5.0)
    if left:
        os.kill(pid, signal.SIGKILL)
    assert not left, "the child outlived its killed parent"
