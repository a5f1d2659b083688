"""Where GA candidates are evaluated: this process, local worker processes or a Dask cluster.

Stage contract: takes an :class:`~curvelab.design.Evaluator` (or the
:class:`~curvelab.design.EvaluatorSpec` that rebuilds it) and rows of GA vectors
``X (p, n_var)``; gives, in the order of the rows, each row's ``(F, G, scores)`` from
:meth:`Evaluator.evaluate`. Every back-end returns the same values, so results never depend on
where they were computed.

* :class:`SerialExecutor`: in this process, with the caller's evaluator.
* :class:`ProcessExecutor`: a pool of local processes created once per run. Given the
  parent's evaluator on Linux, the workers are forked from it ("fork"): each starts with the
  parent's evaluator, factorisation included, shared copy-on-write (nothing pickled, nothing
  rebuilt; the pool is up in ~0.1 s). Given a spec, or off Linux, they start with "spawn" and
  each builds its own evaluator once, in the pool's initializer (the factorisation cannot be
  pickled; importing and building cost ~1-2 s per worker). Workers die with their parent: on
  Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, elsewhere (and as a fallback) a thread that exits
  the worker when its parent process id changes, so ``kill -9`` of the parent leaves no worker
  behind (with "spawn", multiprocessing's resource tracker then sees its pipe close and exits).
  Each worker lets OpenBLAS use one thread (:func:`limit_blas_threads`): two workers on two
  cores, each with two BLAS threads, only contend.
* :class:`DaskExecutor`: an existing Dask scheduler (an address or a ``distributed.Client``);
  the spec is scattered once (the mesh travels once per worker), and every worker process
  builds its evaluator once, all at the same time, when the executor starts (keyed by the
  spec's content hash).

Batching: :meth:`~_Executor.submit` hands a generation's rows out in decreasing chunks
(:func:`guided_chunks`: a share of what is left per task, down to one row), so a generation
costs about a dozen tasks (~5 ms of dispatch on 40 rows) and the workers finish within about
one evaluation of each other. It returns at once; the caller does its own serial work (the
checkpoint of the previous generation) while the workers evaluate, and collects the results
in row order with ``result()``.

Why not pymoo's own runners (``pymoo.parallelization``: ``StarmapParallelization``,
``DaskParallelization``): they map a function object that carries the problem over single
vectors, so the problem (here the evaluator with its factorisation) travels with every task and
would be rebuilt per task; they own no pool (no initializer to build the evaluator once per
worker, no worker lifetime), and ``DaskParallelization`` submits one task per vector and waits
for each in turn. The GA here is driven by ask/tell (:mod:`curvelab.optimize`), which also lets a
resumed run answer replayed generations from its checkpoint without evaluating anything.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time

import numpy as np

from curvelab.errors import InputError

__all__ = ["SerialExecutor", "ProcessExecutor", "DaskExecutor", "make_executor", "die_with_parent",
           "guided_chunks", "START_METHODS", "blas_threads", "limit_blas_threads",
           "runs_of", "map_runs", "check_workers"]  # fmt: skip

_WORKER: dict = {}  # per worker process: the evaluator(s) it built
_INHERIT: dict = {}  # in the parent: token -> evaluator, for the workers forked while it lives
START_METHODS = ("auto", "fork", "spawn")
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


def guided_chunks(n: int, workers: int) -> list[tuple[int, int]]:
    """Row ranges ``[a, b)`` covering ``0..n``, each ``ceil(left / (2 workers))`` rows long:
    large tasks first (little dispatch), single rows at the end (the workers finish together).
    40 rows on 2 workers: 10, 8, 6, 4, 3, 3, 2, 1, 1, 1, 1."""
    out, a, per = [], 0, 2 * max(int(workers), 1)
    while a < n:
        b = a + max(1, -(-(n - a) // per))
        out.append((a, min(b, n)))
        a = b
    return out


_BLAS_SYMBOLS = ("openblas", "scipy_openblas", "scipy_openblas64_", "openblas64_")


def check_workers(workers) -> int:
    """``workers`` as an int, or InputError unless it is an integer >= 1."""
    try:
        ok = not isinstance(workers, bool) and int(workers) == workers and workers >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
    return int(workers)


def runs_of(items: list, workers: int) -> list[list]:
    """Consecutive runs of ``items``: one for a single worker, about 4 per worker otherwise
    (so the workers finish within about a run of each other)."""
    n = 1 if workers == 1 else min(len(items), 4 * int(workers))
    bounds = np.linspace(0, len(items), n + 1).round().astype(int) if items else [0, 0]
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def map_runs(fn, runs: list, *args, workers: int = 1, progress=None, desc: str = "") -> list:
    """``[fn(run, *args) for run in runs]``, here or in a pool of ``workers`` processes forked
    for this call (``fn`` and its arguments then travel to the workers by pickling; the results
    come back the same way, in order). ``progress``: a wrapper ``progress(iterable, desc=...)``
    or the ``enabled`` flag of :func:`curvelab.progress.progress`."""
    from curvelab.progress import progress as _bar

    def bar(it, total, desc, enabled):
        return (
            enabled(it, desc=desc)
            if callable(enabled)
            else _bar(it, total=total, desc=desc, enabled=enabled)
        )

    if workers == 1 or len(runs) <= 1:
        return [fn(r, *args) for r in bar(runs, total=len(runs), desc=desc, enabled=progress)]
    import concurrent.futures as cf
    import multiprocessing as mp

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    with cf.ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as ex:
        futs = [ex.submit(fn, r, *args) for r in runs]
        for _ in bar(cf.as_completed(futs), total=len(futs), desc=desc, enabled=progress):
            pass
        return [f.result() for f in futs]


def _blas_libraries() -> list:
    """``(path, get, set)`` of every OpenBLAS this process has loaded (numpy and scipy each
    bundle one), from ``/proc/self/maps`` (Linux; an empty list elsewhere)."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and ".so" in ln})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for pre in _BLAS_SYMBOLS:  # scipy's wheels prefix the names, 64-bit builds suffix them
            suffix = "64_" if pre.endswith("64_") else ""
            base = pre[: -len(suffix)] if suffix else pre
            get = getattr(lib, f"{base}_get_num_threads{suffix}", None)
            put = getattr(lib, f"{base}_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                out.append((path, get, put))
                break
    return out


def blas_threads() -> list[int]:
    """Threads of each OpenBLAS loaded in this process (Linux; empty elsewhere)."""
    return [int(get()) for _, get, _ in _blas_libraries()]


def limit_blas_threads(n: int = 1) -> None:
    """Let every loaded OpenBLAS use ``n`` threads: a worker is one of ``workers`` processes
    on as many cores, and OpenBLAS's own threads on top of them only contend (kitten, one
    process: 70-82 ms CPU per GA evaluation with 2 BLAS threads, 39-41 ms with 1)."""
    for _, _, put in _blas_libraries():
        put(int(n))


def _worker_init(spec, parent_pid: int, token=None) -> None:
    die_with_parent(parent_pid)
    limit_blas_threads(1)
    _WORKER["ev"] = _INHERIT[token] if spec is None else spec.build()
    _INHERIT.clear()  # this worker's copy of the parent's table: only its own evaluator is used


def _worker_eval_rows(X: np.ndarray) -> list:
    ev = _WORKER["ev"]
    return [ev.evaluate(x) for x in X]


def _worker_decode_rows(X: np.ndarray) -> list:
    ev = _WORKER["ev"]
    return [ev.decode(x) for x in X]


def _worker_ping() -> int:
    return os.getpid()


def _worker_score(task: tuple):
    objective, x = task
    return _WORKER["ev"].score_by(objective, x)


_BUILD_LOCK = threading.Lock()


def _dask_evaluator(key: str, spec):
    """This Dask worker process's evaluator for ``key``, built on first use."""
    with _BUILD_LOCK:
        ev = _WORKER.get(key)
        if ev is None:
            ev = _WORKER[key] = spec.build()
        return ev


def _dask_build(key: str, spec) -> int:
    """Build this worker process's evaluator now (at executor start, on every worker at once)."""
    _dask_evaluator(key, spec)
    return os.getpid()


def _dask_eval_chunk(X: np.ndarray, key: str, spec):
    """Evaluate rows of ``X`` on a Dask worker, building its evaluator once per process."""
    ev = _dask_evaluator(key, spec)
    with _WORKER.setdefault(f"lock:{key}", threading.Lock()):
        # threads of one worker share the evaluator (SuperLU solves are not re-entrant)
        return [ev.evaluate(x) for x in X]


def _dask_score_chunk(X: np.ndarray, objective: str, key: str, spec):
    """:meth:`Evaluator.score_by` of rows of ``X`` on a Dask worker (its evaluator built once)."""
    ev = _dask_evaluator(key, spec)
    with _WORKER.setdefault(f"lock:{key}", threading.Lock()):
        return [ev.score_by(objective, x) for x in X]


def _dask_decode_chunk(X: np.ndarray, key: str, spec):
    """:meth:`Evaluator.decode` of rows of ``X`` on a Dask worker."""
    ev = _dask_evaluator(key, spec)
    with _WORKER.setdefault(f"lock:{key}", threading.Lock()):
        return [ev.decode(x) for x in X]


class _Pending:
    """Results of rows handed out by :meth:`_Executor.submit`, in row order, from ``result()``
    (computed there by ``get``: a serial executor evaluates only when asked)."""

    def __init__(self, get):
        self._get, self._out = get, None

    def result(self) -> list:
        if self._out is None:
            self._out = self._get()
        return self._out


class _Executor:
    """``map``: ``(F, G, scores)`` of each row by the evaluator's own objective; ``scores``:
    :class:`~curvelab.estimate.Scores` of each row by another objective ("sliced", "full") on
    the same workers and evaluators (no second pool, no second factorisation)."""

    def map(self, X) -> list:
        return self.submit(X).result()

    def submit(self, X) -> _Pending:
        """Start evaluating the rows of ``X``; ``result()`` gives what :meth:`map` gives."""
        raise NotImplementedError

    def scores(self, X, objective: str) -> list:
        return [p.result() for p in self.submit_scores(X, objective)]

    def submit_scores(self, X, objective: str) -> list:
        """Start scoring every row of ``X`` by ``objective``, one task per row (the slow
        objectives take seconds: balance beats batching); one :class:`_Pending` per row, so
        the caller can keep each result (checkpoint) while the others are computed."""
        raise NotImplementedError

    def designs(self, X) -> list:
        """:meth:`~curvelab.design.Evaluator.decode` of each row (with the geodesic layer
        budget, one Poisson solve each: the final Pareto set's designs, on the workers)."""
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

    def submit(self, X) -> _Pending:
        X = np.array(X, dtype=float)
        return _Pending(lambda: [self.ev.evaluate(x) for x in X])

    def submit_scores(self, X, objective: str) -> list:
        rows = np.array(X, dtype=float)
        return [_Pending(lambda x=x: self.ev.score_by(objective, x)) for x in rows]

    def designs(self, X) -> list:
        return [self.ev.decode(x) for x in X]


class ProcessExecutor(_Executor):
    """``workers`` local processes, each with the evaluator ``source`` gives.

    Parameters
    ----------
    source : the parent's :class:`~curvelab.design.Evaluator` (forked workers start with it,
        on Linux) or an :class:`~curvelab.design.EvaluatorSpec` (or anything with ``build()``:
        spawned workers build their own)
    workers : int, processes
    start : "auto" (fork when given an evaluator on Linux, else spawn), "fork" or "spawn"

    The pool starts here, all its workers at once (once per run), and is shut down by
    :meth:`close`; the workers die with this process (:func:`die_with_parent`).
    """

    def __init__(self, source, workers: int, start: str = "auto"):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if start not in START_METHODS:
            raise InputError(f"start: expected one of {list(START_METHODS)}, got {start!r}")
        self.workers = int(workers)
        built = not hasattr(source, "build")
        if start == "auto":
            start = "fork" if built and sys.platform.startswith("linux") else "spawn"
        if start == "fork" and "fork" not in mp.get_all_start_methods():
            raise InputError("start: 'fork' is not available on this platform")
        self.start = start
        self._token = None
        if start == "fork":
            self._token = object()
            _INHERIT[self._token] = source if built else source.build()
            spec = None
        else:
            spec = source.spec() if built else source
        self.pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=mp.get_context(start),
            initializer=_worker_init,
            initargs=(spec, os.getpid(), self._token),
        )
        # start every worker now (fork: from this state; spawn: their builds run side by side);
        # before a fork the parent's objects are frozen out of the collector, so the workers'
        # collections neither walk nor copy-on-write the pages they inherit (Python's gc notes)
        if start == "fork":
            gc.freeze()
        try:
            for f in [self.pool.submit(_worker_ping) for _ in range(self.workers)]:
                f.result()
        finally:
            if start == "fork":
                gc.unfreeze()

    def submit(self, X) -> _Pending:
        X = np.array(X, dtype=float)
        futs = [self.pool.submit(_worker_eval_rows, X[a:b])
                for a, b in guided_chunks(len(X), self.workers)]  # fmt: skip
        return _Pending(lambda: [r for f in futs for r in f.result()])

    def submit_scores(self, X, objective: str) -> list:
        futs = [self.pool.submit(_worker_score, (objective, np.array(x, dtype=float))) for x in X]
        return [_Pending(f.result) for f in futs]

    def designs(self, X) -> list:
        X = np.array(X, dtype=float)
        futs = [self.pool.submit(_worker_decode_rows, X[a:b])
                for a, b in guided_chunks(len(X), self.workers)]  # fmt: skip
        return [d for f in futs for d in f.result()]

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        _INHERIT.pop(self._token, None)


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
        workers = list(self.client.scheduler_info().get("workers", {}))
        # every worker builds its evaluator now, all at once (not one by one on first tasks)
        builds = [self.client.submit(_dask_build, self.key, self.spec, workers=[w], pure=False,
                                     allow_other_workers=False) for w in workers]  # fmt: skip
        self.client.gather(builds)
        self.n = max(1, len(workers))  # worker processes (threads of one share its evaluator)

    def submit(self, X) -> _Pending:
        X = np.array(X, dtype=float)
        futs = [self.client.submit(_dask_eval_chunk, X[a:b], self.key, self.spec, pure=False)
                for a, b in guided_chunks(len(X), self.n)]  # fmt: skip
        return _Pending(lambda: [r for part in self.client.gather(futs) for r in part])

    def submit_scores(self, X, objective: str) -> list:
        X = np.array(X, dtype=float)
        futs = [self.client.submit(_dask_score_chunk, X[i : i + 1], objective, self.key,
                                   self.spec, pure=False) for i in range(len(X))]  # fmt: skip
        return [_Pending(lambda f=f: f.result()[0]) for f in futs]

    def designs(self, X) -> list:
        X = np.array(X, dtype=float)
        futs = [self.client.submit(_dask_decode_chunk, X[a:b], self.key, self.spec, pure=False)
                for a, b in guided_chunks(len(X), self.n)]  # fmt: skip
        return [d for part in self.client.gather(futs) for d in part]

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_executor(ev, *, workers: int = 1, dask=None, dask_timeout: float = 5.0,
                  start: str = "auto") -> _Executor:  # fmt: skip
    """The executor for ``ev``: Dask when ``dask`` is given, processes when ``workers > 1``,
    else this process.

    Parameters
    ----------
    ev : Evaluator
    workers : int >= 1, local worker processes
    dask : str address of a Dask scheduler or a ``distributed.Client`` (overrides ``workers``)
    dask_timeout : float, s, how long to wait for the scheduler
    start : how local workers start (:class:`ProcessExecutor`): "auto", "fork" or "spawn"
    """
    check_workers(workers)
    if dask is not None:
        return DaskExecutor(ev.spec(), dask, dask_timeout)
    if workers > 1:
        return ProcessExecutor(ev, workers, start=start)
    return SerialExecutor(ev)
