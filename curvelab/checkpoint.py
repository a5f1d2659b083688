"""Optimisation checkpoints: plain data in one NPZ file, checked against a schema on reading.

Stage contract: takes the state :func:`curvelab.optimize.optimize` needs to resume a run — the
run key (a content hash of model and parameters), the first population ``X0 (p, n_var)``, every
evaluated GA vector with its :class:`~curvelab.estimate.Scores` (in evaluation order) and the
per-generation history, and the sliced / full-metric evaluations of the stages after the GA
(:func:`curvelab.optimize.optimize_model`) — and writes it atomically as one ``.npz``
(:func:`save_checkpoint`);
:func:`load_checkpoint` gives it back or raises a one-line :class:`~curvelab.errors.InputError`.

Format (version :data:`VERSION`), members of the NPZ (``numpy.savez``), nothing else:

==================  ===============  ===============================================
member              dtype, shape     meaning
==================  ===============  ===============================================
``meta``            uint8 ``(k,)``   UTF-8 JSON: ``format``, ``version``, ``key``,
                                     ``history`` (list of rows), ``sources`` (one
                                     Scores.source per evaluation), ``fine_key``,
                                     ``fine_sources``, ``fine_history``
``X0``              float64 (p, v)   the first population
``archive_X``       float64 (c, v)   every evaluated GA vector
``archive_scores``  float64 (c, 6)   VE, VU, VO, SE, n_layers, thickness_violation
``fine_X``          float64 (f, v)   every GA vector scored by the sliced or the
                                     full metric after the GA (the re-rank and the
                                     full-metric stage), in evaluation order
``fine_scores``     float64 (f, 7)   the six above and n_thickness_violations
==================  ===============  ===============================================

Version 3 files (the GA alone: no ``fine_*`` members or keys) are still read, with an empty
fine archive.

Reading never unpickles (``np.load(..., allow_pickle=False)``: a pickle, or an object array in
the NPZ, is refused, never executed). The GA's own state (population, random generator) is not
stored: the optimiser replays the run from ``X0``, answering every evaluation from the archive,
which reproduces the uninterrupted run bit for bit (NSGA-II is deterministic given its seed and
its evaluations) at the cost of the GA's bookkeeping only (milliseconds per generation).
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from curvelab.errors import InputError
from curvelab.estimate import Scores

__all__ = ["VERSION", "FORMAT", "Checkpoint", "save_checkpoint", "load_checkpoint",
           "FINE_HISTORY_KEYS"]  # fmt: skip

FORMAT = "curvelab-optimize-checkpoint"
VERSION = 4  # 1 was a pickle (no longer read); 2 had no rejection rates in the history;
# 3 had no fine archive (still read)
READS = (3, 4)
# per generation: evaluations so far, best feasible VE / V_U, feasible count, seconds, and the
# fraction of that generation's candidates each constraint rejected (and that failed to score)
HISTORY_KEYS = ("gen", "evals", "best_VE", "best_VU", "feasible", "s",
                "rej_V_O", "rej_thickness", "rej_layers", "rej_failed")  # fmt: skip
# per generation of the full-metric stage (curvelab.choice.refine_by_full_metric)
FINE_HISTORY_KEYS = ("gen", "full_evals", "sliced_evals", "best_total", "best_VE", "best_VU",
                     "sigma", "s")  # fmt: skip
_SCORE_FIELDS = ("VE", "VU", "VO", "SE", "n_layers", "thickness_violation")
_FINE_FIELDS = (*_SCORE_FIELDS, "n_thickness_violations")
_MEMBERS = {"meta", "X0", "archive_X", "archive_scores", "fine_X", "fine_scores"}
_MEMBERS_V3 = {"meta", "X0", "archive_X", "archive_scores"}


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """What a resumed run needs (see the module notes).

    Attributes
    ----------
    key : str, hex content hash of model and parameters (``curvelab.optimize.run_key``)
    X0 : (p, n_var) float64, the first population
    archive : dict ``x.tobytes() -> Scores`` of every evaluated GA vector, in evaluation order
    history : list of dicts with the keys :data:`HISTORY_KEYS`, one per finished generation
    fine : list of ``(x, Scores)``: the sliced and full-metric evaluations after the GA, in
        evaluation order (``Scores.source`` says which)
    fine_key : str, hex content hash of what the fine scores depend on beyond ``key`` (the
        metric's parameters); "" when there are none yet
    fine_history : list of dicts with the keys :data:`FINE_HISTORY_KEYS`
    """

    key: str
    X0: np.ndarray
    archive: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    fine: list = field(default_factory=list)
    fine_key: str = ""
    fine_history: list = field(default_factory=list)

    @property
    def n_var(self) -> int:
        return int(self.X0.shape[1])


def _to_arrays(ckpt: Checkpoint) -> dict:
    n_var = ckpt.n_var
    X = np.array([np.frombuffer(k, dtype=np.float64) for k in ckpt.archive], dtype=np.float64)
    S = np.array(
        [[float(getattr(s, f)) for f in _SCORE_FIELDS] for s in ckpt.archive.values()],
        dtype=np.float64,
    )
    FX = np.array([np.asarray(x, dtype=np.float64) for x, _ in ckpt.fine], dtype=np.float64)
    FS = np.array([[float(getattr(s, f)) for f in _FINE_FIELDS] for _, s in ckpt.fine],
                  dtype=np.float64)  # fmt: skip
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "key": ckpt.key,
        "history": [{k: row[k] for k in HISTORY_KEYS} for row in ckpt.history],
        "sources": [s.source for s in ckpt.archive.values()],
        "fine_key": ckpt.fine_key,
        "fine_sources": [s.source for _, s in ckpt.fine],
        "fine_history": [{k: row[k] for k in FINE_HISTORY_KEYS} for row in ckpt.fine_history],
    }
    text = json.dumps(meta, allow_nan=True).encode("utf-8")
    return {
        "meta": np.frombuffer(text, dtype=np.uint8),
        "X0": np.ascontiguousarray(ckpt.X0, dtype=np.float64),
        "archive_X": X.reshape(-1, n_var),
        "archive_scores": S.reshape(-1, len(_SCORE_FIELDS)),
        "fine_X": FX.reshape(-1, n_var),
        "fine_scores": FS.reshape(-1, len(_FINE_FIELDS)),
    }


def save_checkpoint(path, ckpt: Checkpoint) -> Path:
    """Write ``ckpt`` to ``path`` (an ``.npz``) through a temporary file and ``os.replace``."""
    from curvelab.outputs import atomic_write

    buf = io.BytesIO()
    np.savez(buf, **_to_arrays(ckpt))
    return atomic_write(path, buf.getvalue())


def _read_members(path: Path) -> dict:
    where = f"checkpoint {str(path)!r}"
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):  # a plain .npy array
            raise InputError(f"{where}: not a curvelab optimisation checkpoint")
        with npz:
            names = set(npz.files)
            if names not in (_MEMBERS, _MEMBERS_V3):
                raise InputError(
                    f"{where}: not a curvelab optimisation checkpoint (members {sorted(names)}, "
                    f"expected {sorted(_MEMBERS)})"
                )
            return {k: npz[k] for k in names}
    except InputError:
        raise
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, MemoryError) as exc:
        why = "pickled data refused" if "pickle" in str(exc) else type(exc).__name__
        raise InputError(f"{where} is unreadable ({why})") from None


def _check_array(where: str, name: str, a: np.ndarray, dtype, ndim: int) -> None:
    if a.dtype != dtype or a.ndim != ndim:
        raise InputError(
            f"{where}: {name} must be {np.dtype(dtype).name} with {ndim} dimensions, "
            f"got {a.dtype} {a.shape}"
        )


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_meta(where: str, raw: np.ndarray, n_evals: int) -> dict:
    _check_array(where, "meta", raw, np.uint8, 1)
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise InputError(f"{where}: meta is not UTF-8 JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f"{where}: not a curvelab optimisation checkpoint")
    if meta.get("version") not in READS:
        raise InputError(f"{where}: version {meta.get('version')!r}, this curvelab reads {VERSION}")
    key, history, sources = meta.get("key"), meta.get("history"), meta.get("sources")
    hexdigits = set("0123456789abcdef")
    if not (isinstance(key, str) and 0 < len(key) <= 128 and set(key) <= hexdigits):
        raise InputError(f"{where}: key must be a hex string")
    if not isinstance(history, list) or not all(
        isinstance(r, dict) and set(r) == set(HISTORY_KEYS) and all(_number(r[k]) for k in r)
        for r in history
    ):
        raise InputError(f"{where}: history must be rows with the keys {list(HISTORY_KEYS)}")
    if [r["gen"] for r in history] != list(range(1, len(history) + 1)):
        raise InputError(f"{where}: history generations must run 1..{len(history)}")
    if not (isinstance(sources, list) and len(sources) == n_evals):
        raise InputError(f"{where}: sources must list {n_evals} names, one per evaluation")
    if not all(isinstance(s, str) and len(s) <= 64 for s in sources):
        raise InputError(f"{where}: sources must be short strings")
    return meta


def _check_fine_meta(where: str, meta: dict, n_fine: int) -> None:
    """The version-4 keys: ``fine_key`` (hex or ""), one source per fine evaluation, and the
    full-metric stage's history rows."""
    key, sources, history = meta.get("fine_key"), meta.get("fine_sources"), meta.get("fine_history")
    if not (isinstance(key, str) and len(key) <= 128 and set(key) <= set("0123456789abcdef")):
        raise InputError(f"{where}: fine_key must be a hex string")
    if not (isinstance(sources, list) and len(sources) == n_fine):
        raise InputError(f"{where}: fine_sources must list {n_fine} names, one per evaluation")
    if not all(s in ("sliced", "full") for s in sources):
        raise InputError(f"{where}: fine_sources must be 'sliced' or 'full'")
    if not isinstance(history, list) or not all(
        isinstance(r, dict) and set(r) == set(FINE_HISTORY_KEYS) and all(_number(r[k]) for k in r)
        for r in history
    ):
        raise InputError(
            f"{where}: fine_history must be rows with the keys {list(FINE_HISTORY_KEYS)}"
        )


def _scores(where: str, fields: tuple, row: np.ndarray, src: str) -> Scores:
    vals = dict(zip(fields, row.tolist(), strict=True))
    nl = vals.pop("n_layers")
    if not (math.isfinite(nl) and nl == int(nl) and nl >= 0):
        raise InputError(f"{where}: n_layers must be integers >= 0")
    return Scores(**vals, n_layers=int(nl), source=src)


def load_checkpoint(path) -> Checkpoint:
    """Read and check a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    InputError
        One line naming the file: it does not exist, is not an NPZ of exactly the six members
        (four for version 3), holds pickled data or object arrays, or a member has the wrong
        dtype or shape, the JSON is malformed, the version is not one of :data:`READS`, or
        history and archive disagree.
    """
    path = Path(path)
    where = f"checkpoint {str(path)!r}"
    if not path.is_file():
        raise InputError(f"{where} does not exist")
    a = _read_members(path)
    X0, X, S = a["X0"], a["archive_X"], a["archive_scores"]
    for name, arr in (("X0", X0), ("archive_X", X), ("archive_scores", S)):
        _check_array(where, name, arr, np.float64, 2)
    n_var = X0.shape[1]
    if len(X0) < 1 or n_var < 1 or X.shape[1] != n_var:
        raise InputError(f"{where}: X0 {X0.shape} and archive_X {X.shape} disagree")
    if S.shape != (len(X), len(_SCORE_FIELDS)):
        raise InputError(f"{where}: archive_scores must be ({len(X)}, {len(_SCORE_FIELDS)})")
    if not (np.all(np.isfinite(X0)) and np.all(np.isfinite(X))):
        raise InputError(f"{where}: GA vectors must be finite")
    meta = _check_meta(where, a["meta"], len(X))
    if (meta["version"] == 4) != ("fine_X" in a):
        raise InputError(f"{where}: version {meta['version']} with members {sorted(a)}")
    archive = {}
    for x, row, src in zip(X, S, meta["sources"], strict=True):
        archive[x.tobytes()] = _scores(where, _SCORE_FIELDS, row, src)
    if "fine_X" not in a:  # version 3: the GA alone
        return Checkpoint(key=meta["key"], X0=X0, archive=archive, history=meta["history"])
    FX, FS = a["fine_X"], a["fine_scores"]
    for name, arr in (("fine_X", FX), ("fine_scores", FS)):
        _check_array(where, name, arr, np.float64, 2)
    if FX.shape[1] != n_var or FS.shape != (len(FX), len(_FINE_FIELDS)):
        raise InputError(f"{where}: fine_X {FX.shape} and fine_scores {FS.shape} disagree")
    if not np.all(np.isfinite(FX)):
        raise InputError(f"{where}: GA vectors must be finite")
    _check_fine_meta(where, meta, len(FX))
    fine = [(x.copy(), _scores(where, _FINE_FIELDS, row, src))
            for x, row, src in zip(FX, FS, meta["fine_sources"], strict=True)]  # fmt: skip
    return Checkpoint(
        key=meta["key"], X0=X0, archive=archive, history=meta["history"], fine=fine,
        fine_key=meta["fine_key"], fine_history=meta["fine_history"],
    )  # fmt: skip
