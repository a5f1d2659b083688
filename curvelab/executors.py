"""Where GA candidates are evaluated: this process, local worker processes or a Dask cluster.

Stage contract: takes an :class:`~curvelab.design.Evaluator` (or the
:class:`~curvelab.design.EvaluatorSpec` that rebuilds it) and rows of GA vectors
``X (p, n_var)``; gives, in the order of the rows, each row's ``(F, G, scores)`` from
:meth:`Evaluator.evaluate`. Every back-end returns the same values, so results never depend on
where they were computed.

* :class:`SerialExecutor`: in this process, with the caller's evaluator.
* :class:`ProcessExecutor`: a pool of local processes (started with "spawn") created once per
  run; each worker builds its own evaluator once, in the pool's initializer (the factorisation
  cannot be pickled, and rebuilding it per task would cost seconds). Workers die with their
  parent: on Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, elsewhere (and as a fallback) a thread
  that exits the worker when its parent process id changes, so ``kill -9`` of the parent leaves
  no worker behind, and with the workers gone multiprocessing's resource tracker sees its pipe
  close and exits too.
* :class:`DaskExecutor`: an existing Dask scheduler (an address or a ``distributed.Client``);
  the spec is scattered once, and each worker process builds its evaluator once, keyed by the
  spec's content hash.

Why not pymoo's own runners (``pymoo.parallelization``: ``StarmapParallelization``,
``DaskParallelization``): they map a function object that carries the problem over single
vectors, so the problem (here the evaluator with its factorisation) travels with every task and
would be rebuilt per task; they own no pool (no initializer to build the evaluator once per
worker, no worker lifetime), and ``DaskParallelization`` submits one task per vector and waits
for each in turn. The GA here is driven by ask/tell (:mod:`curvelab.optimize`), which also lets a
resumed run answer replayed generations from its checkpoint without evaluating anything.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import numpy as np

from curvelab.errors import InputError

__all__ = ["SerialExecutor", "ProcessExecutor", "DaskExecutor", "make_executor", "die_with_parent"]

_WORKER: dict = {}  # per worker process: the evaluator(s) it built
PARENT_POLL_S = 0.5  # s, how often the fallback watch thread checks the parent


def die_with_parent(parent_pid: int, *, prctl: bool = True, watch: bool = True) -> None:
    """Make this process exit when the process ``parent_pid`` (its parent) dies.

    Parameters
    ----------
    parent_pid : int, the parent's process id (``os.getpid()`` in the parent)
    prctl : bool, Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` through ctypes, so the kernel
        kills this process when its parent exits, however the parent dies
    watch : bool, a daemon thread that polls ``os.getppid()`` every :data:`PARENT_POLL_S` s and
        calls ``os._exit(1)`` once the parent is gone (the process was re-parented): the
        portable fallback
    """
    if prctl and sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            pr_set_pdeathsig = 1
            libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before this call
        os._exit(1)
    if not watch:
        return

    def poll():
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=poll, name="curvelab-parent-watch", daemon=True).start()


def _worker_init(spec, parent_pid: int) -> None:
    die_with_parent(parent_pid)
    _WORKER["ev"] = spec.build()


def _worker_eval(x: np.ndarray):
    return _WORKER["ev"].evaluate(x)


def _worker_score(task: tuple):
    objective, x = task
    return _WORKER["ev"].score_by(objective, x)


def _dask_eval_chunk(X: np.ndarray, key: str, spec):
    """Evaluate rows of ``X`` on a Dask worker, building its evaluator once per process."""
    lock = _WORKER.setdefault("lock", threading.Lock())
    with lock:  # threads of one worker share the evaluator (SuperLU solves are not re-entrant)
        ev = _WORKER.get(key)
        if ev is None:
            ev = _WORKER[key] = spec.build()
        return [ev.evaluate(x) for x in X]


def _dask_score_chunk(X: np.ndarray, objective: str, key: str, spec):
    """:meth:`Evaluator.score_by` of rows of ``X`` on a Dask worker (its evaluator built once)."""
    lock = _WORKER.setdefault("lock", threading.Lock())
    with lock:
        ev = _WORKER.get(key)
        if ev is None:
            ev = _WORKER[key] = spec.build()
        return [ev.score_by(objective, x) for x in X]


class _Executor:
    """``map``: ``(F, G, scores)`` of each row by the evaluator's own objective; ``scores``:
    :class:`~curvelab.estimate.Scores` of each row by another objective ("sliced", "full") on
    the same workers and evaluators (no second pool, no second factorisation)."""

    def map(self, X) -> list:
        raise NotImplementedError

    def scores(self, X, objective: str) -> list:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(_Executor):
    """Evaluate in this process with ``ev`` (an :class:`~curvelab.design.Evaluator`)."""

    def __init__(self, ev):
        self.ev = ev

    def map(self, X) -> list:
        return [self.ev.evaluate(x) for x in X]

    def scores(self, X, objective: str) -> list:
        return [self.ev.score_by(objective, x) for x in X]


class ProcessExecutor(_Executor):
    """``workers`` local processes, each with the evaluator that ``spec.build()`` gives.

    The pool starts here (once per run) and is shut down by :meth:`close`; the workers die with
    this process (:func:`die_with_parent`).
    """

    def __init__(self, spec, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.workers = int(workers)
        self.pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(spec, os.getpid()),
        )

    def map(self, X) -> list:
        chunk = max(1, len(X) // (2 * self.workers))
        return list(self.pool.map(_worker_eval, list(X), chunksize=chunk))

    def scores(self, X, objective: str) -> list:
        # one task per row: the slow objectives take seconds each, so balance beats batching
        return list(self.pool.map(_worker_score, [(objective, x) for x in X]))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(_Executor):
    """Evaluate on the workers of a Dask scheduler (``address`` or a ``distributed.Client``).

    A scheduler that does not answer within ``timeout`` s raises :class:`InputError`.
    """

    def __init__(self, spec, address, timeout: float = 5.0):
        try:
            from distributed import Client
        except ImportError:
            raise InputError("dask: the 'distributed' package is not installed") from None
        self._own = not hasattr(address, "submit")
        if self._own:
            try:
                self.client = Client(address, timeout=f"{timeout}s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(
                    f"dask: no scheduler answers at {address!r} within {timeout:g} s "
                    f"({type(exc).__name__})"
                ) from None
        else:
            self.client = address
        self.key = spec.key
        self.spec = self.client.scatter(spec, broadcast=True)
        info = self.client.scheduler_info()
        self.n = max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def map(self, X) -> list:
        X = np.asarray(X)
        chunks = np.array_split(X, min(len(X), 2 * self.n)) if len(X) else []
        futs = [
            self.client.submit(_dask_eval_chunk, c, self.key, self.spec, pure=False) for c in chunks
        ]
        return [r for part in self.client.gather(futs) for r in part]

    def scores(self, X, objective: str) -> list:
        X = np.asarray(X)
        futs = [
            self.client.submit(_dask_score_chunk, X[i : i + 1], objective, self.key, self.spec,
                               pure=False)
            for i in range(len(X))
        ]  # fmt: skip
        return [r for part in self.client.gather(futs) for r in part]

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_executor(ev, *, workers: int = 1, dask=None, dask_timeout: float = 5.0) -> _Executor:
    """The executor for ``ev``: Dask when ``dask`` is given, processes when ``workers > 1``,
    else this process.

    Parameters
    ----------
    ev : Evaluator
    workers : int >= 1, local worker processes
    dask : str address of a Dask scheduler or a ``distributed.Client`` (overrides ``workers``)
    dask_timeout : float, s, how long to wait for the scheduler
    """
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
    if dask is not None:
        return DaskExecutor(ev.spec(), dask, dask_timeout)
    if workers > 1:
        return ProcessExecutor(ev.spec(), workers)
    return SerialExecutor(ev)
