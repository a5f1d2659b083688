"""Filling a closed triangle surface with tetrahedra: TetGen (conforming, the default; run in a
forked child, so that a crash in it cannot take the caller down) and fTetWild (``pytetwild``,
for broken surfaces). :func:`curvelab.io.load_model` validates what they give
(:func:`curvelab.tetmesh.validate`) like any other input.
"""

from __future__ import annotations

import os
import tempfile
import threading

import numpy as np

from curvelab.errors import InputError
from curvelab.tetmesh import MAX_TARGET_TETS, check_surface, check_target_tets, tet_volumes

__all__ = ["MESHERS", "tetrahedralize", "tetrahedralize_robust"]

_TETGEN_LOCK = threading.Lock()  # without fork, TetGen runs here and changes the working folder


def tetrahedralize(
    Vs,
    Fs,
    *,
    target_tets: int | None = None,
    max_volume: float | None = None,
    quality: bool = True,
    source: str = "",
    max_tets: int = MAX_TARGET_TETS,
) -> tuple[np.ndarray, np.ndarray]:
    """Fill a closed, manifold triangle surface with tetrahedra (TetGen).

    Parameters
    ----------
    Vs : (n,3) array_like, surface vertices (any length unit; the output has the same unit)
    Fs : (k,3) array_like of int, surface triangles
    target_tets : int, optional
        Approximate number of tets wanted (within ~20 % when reachable). TetGen keeps every
        surface triangle, so a fine surface cannot give fewer tets than a run without a volume
        bound (``kitten_nf20k.off``: ~97k); that run comes first, and when it is short of the
        target a volume bound is chosen from its tet volumes and corrected once (up to three
        TetGen runs; the closest is returned). Overrides ``max_volume``.
    max_volume : float, optional
        Upper bound on a tet's volume (unit^3); ignored when ``target_tets`` is given.
    quality : bool
        TetGen's ``-q`` refinement (radius-edge ratio <= 1.5).
    source : str
        Name for error messages.
    max_tets : int
        Bound on work: ``target_tets`` above it, or a ``max_volume`` that would need more
        tets than this (enclosed volume / ``max_volume``), is refused before TetGen runs.

    Returns
    -------
    V : (p,3) float64, T : (m,4) int64, positively oriented.

    Raises
    ------
    InputError
        From :func:`check_surface`, for bad options, or when TetGen fails (e.g. a
        self-intersecting surface).
    """
    src = source or None
    V, F = check_surface(Vs, Fs, source=source)
    target_tets = check_target_tets(target_tets, max_tets)
    if target_tets is None and max_volume is not None:
        ok = isinstance(max_volume, int | float | np.integer | np.floating) and not isinstance(
            max_volume, bool | np.bool_
        )
        if not (ok and np.isfinite(max_volume) and max_volume > 0):
            raise InputError(
                f"max_volume: expected a finite volume > 0, got {repr(max_volume)[:40]}"
            )
        enclosed = abs(np.einsum("ij,ij->", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]]))) / 6
        if enclosed / max_volume > max_tets:
            raise InputError(
                f"max_volume: {max_volume:.3g} would need about {enclosed / max_volume:.3g} "
                f"tetrahedra, above the limit of {max_tets} "
                "(raise max_tets, --max-tets on the command line)"
            )
    used = np.unique(F)
    if len(used) < len(V):  # stray points would become TetGen vertices: drop them
        remap = np.full(len(V), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        V, F = V[used], remap[F]
    Fi = F.astype(np.int32)
    if target_tets is None:
        Vt, Tt = _tetgen(V, Fi, max_volume, quality, src)
    else:
        # Tets near the surface are as small as its triangles whatever the volume bound, so
        # enclosed volume / target gives far too many on a fine surface. Run without a bound
        # first (the fewest tets TetGen makes here); if that is short of the target, pick the
        # bound a at which splitting its tets would reach the target (sum max(1, v/a)), then
        # correct once with the model m(a) = m0 + c / a.
        tol = 0.2
        runs = [_tetgen(V, Fi, None, quality, src)]
        m0 = len(runs[0][1])
        if m0 < target_tets * (1 - tol):
            v = np.abs(tet_volumes(*runs[0]))
            a1 = _split_bound(v, target_tets)
            runs.append(_tetgen(V, Fi, a1, quality, src))
            m1 = len(runs[-1][1])
            if abs(m1 / target_tets - 1) > tol and m1 > m0:
                runs.append(_tetgen(V, Fi, a1 * (m1 - m0) / (target_tets - m0), quality, src))
        Vt, Tt = min(runs, key=lambda r: abs(len(r[1]) - target_tets))
    neg = tet_volumes(Vt, Tt) < 0
    if neg.any():
        Tt[neg] = Tt[neg][:, [0, 1, 3, 2]]
    return Vt, Tt


MESHERS = ("tetgen", "ftetwild")


def tetrahedralize_robust(
    Vs,
    Fs,
    *,
    target_tets: int | None = None,
    source: str = "",
    max_tets: int = MAX_TARGET_TETS,
) -> tuple[np.ndarray, np.ndarray]:
    """Fill a possibly broken triangle surface (open, self-intersecting, non-manifold) with
    tetrahedra by fTetWild (``pytetwild``, MPL-2.0): the result lies within an envelope of
    1e-3 x the bounding-box diagonal of the input surface, so it is not conforming to it.

    ``target_tets`` sets the ideal edge length ``(6 sqrt(2) V / target_tets)^(1/3)`` from the
    surface's enclosed volume V (fTetWild's default, diagonal / 20, otherwise); the count it
    reaches is within a factor of about two of the target.

    Returns
    -------
    V : (p,3) float64, T : (m,4) int64, positively oriented.
    """
    src = source or None
    try:
        import pytetwild
    except ImportError:
        raise InputError(
            "mesher ftetwild: the pytetwild package is not installed (pip install pytetwild)", src
        ) from None
    V = np.asarray(Vs, dtype=np.float64)
    F = np.asarray(Fs)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise InputError(
            f"surface: expected (n,3) vertices and (k,3) triangles, got {V.shape}, {F.shape}", src
        )
    target_tets = check_target_tets(target_tets, max_tets)
    kw = {}
    if target_tets is not None:
        enclosed = abs(np.einsum("ij,ij->", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]]))) / 6
        if enclosed > 0:
            kw["edge_length_abs"] = float((6 * np.sqrt(2) * enclosed / target_tets) ** (1 / 3))
    # fTetWild writes a scratch file (__tracked_surface.stl) into the current folder: run it in
    # a temporary one so nothing lands in the user's folder.
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="curvelab-ftetwild-") as scratch:
        try:
            os.chdir(scratch)
            Vt, Tt = pytetwild.tetrahedralize(V, F.astype(np.int32), quiet=True, **kw)
        except Exception as exc:  # the C++ library raises plain RuntimeError/ValueError
            raise InputError(f"fTetWild failed ({' '.join(str(exc).split())[:80]})", src) from None
        finally:
            os.chdir(cwd)
    Vt, Tt = np.asarray(Vt, np.float64), np.asarray(Tt, np.int64)
    if len(Tt) == 0:
        raise InputError("fTetWild produced no tetrahedra (is the surface empty or flat?)", src)
    if len(Tt) > max_tets:
        raise InputError(f"fTetWild produced {len(Tt)} tets, above the limit of {max_tets}", src)
    neg = tet_volumes(Vt, Tt) < 0
    Tt[neg] = Tt[neg][:, [0, 1, 3, 2]]
    return Vt, Tt


def _split_bound(v: np.ndarray, target: int) -> float:
    """Volume bound a with sum(max(1, v / a)) == target (bisection in log a)."""
    lo, hi = float(v.min()) * 1e-3, float(v.sum())
    for _ in range(60):
        a = np.sqrt(lo * hi)
        if np.maximum(1.0, v / a).sum() > target:
            lo = a
        else:
            hi = a
    return float(np.sqrt(lo * hi))


_SELF_INTERSECTION_HINT = (
    "; check for self-intersections, e.g. with pymeshlab's "
    "compute_selection_by_self_intersections_per_face, or use --mesher ftetwild "
    "(fTetWild fills self-intersecting surfaces)"
)


def _tetgen_run(V, F, opts: dict) -> tuple[np.ndarray, np.ndarray]:
    """TetGen itself, in a scratch working folder (on a self-intersecting surface it writes
    ``_skipped.node/.face`` into the working folder; compute code leaves no files behind)."""
    import tetgen

    with tempfile.TemporaryDirectory(prefix="curvelab-tetgen-") as scratch:
        cwd = os.getcwd()
        os.chdir(scratch)
        try:
            out = tetgen.TetGen(V, F).tetrahedralize(**opts)
        finally:
            os.chdir(cwd)
    return (
        np.ascontiguousarray(out[0], dtype=np.float64),
        np.ascontiguousarray(out[1], dtype=np.int64),
    )


def _tetgen_child(w: int, V, F, opts: dict) -> None:
    """Forked child: run TetGen, send ``b"K" + npy(V) + npy(T)`` or ``b"E" + message``, exit."""
    import ctypes
    import faulthandler
    import io as _io
    import signal

    try:
        try:  # die with the parent (Linux): a killed command leaves no TetGen running
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        # TetGen's chatter and glibc's abort message ("free(): invalid next size") are not for
        # the user: the parent turns the outcome into one InputError line.
        os.environ["LIBC_FATAL_STDERR_"] = "1"  # glibc: abort messages to fd 2, not /dev/tty
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        faulthandler.disable()  # pytest's faulthandler writes to a copy of fd 2
        try:
            Vt, Tt = _tetgen_run(V, F, opts)
            buf = _io.BytesIO()
            np.save(buf, Vt, allow_pickle=False)
            np.save(buf, Tt, allow_pickle=False)
            data = b"K" + buf.getvalue()
        except Exception as exc:  # TetGen reports self-intersections etc. as RuntimeError
            lines = str(exc).strip().splitlines()
            data = b"E" + (lines[0] if lines else type(exc).__name__).encode("utf-8", "replace")
        with os.fdopen(w, "wb") as f:
            f.write(data)
    finally:
        os._exit(0)  # never return into the parent's code; skip TetGen's (crashing) cleanup


def _tetgen_isolated(V, F, opts: dict) -> tuple[np.ndarray, np.ndarray] | str:
    """Run TetGen in a forked child process: TetGen corrupts its heap on some self-intersecting
    surfaces (``free(): invalid next size``, SIGABRT), which must not take the caller with it.

    Returns ``(V, T)``, or a one-line reason when TetGen failed or the child died.
    """
    import ctypes  # noqa: F401  (imported before the fork: the child needs no import lock)
    import faulthandler  # noqa: F401
    import io as _io
    import signal  # noqa: F401

    import tetgen  # noqa: F401

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - runs in the child
        os.close(r)
        _tetgen_child(w, V, F, opts)
    os.close(w)
    status = None
    try:
        with os.fdopen(r, "rb") as f:
            data = f.read()
        _, status = os.waitpid(pid, 0)
    finally:
        if status is None:  # interrupted (Ctrl-C): the child goes too
            try:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
    if data[:1] == b"K":
        buf = _io.BytesIO(data[1:])
        try:
            return np.load(buf, allow_pickle=False), np.load(buf, allow_pickle=False)
        except (ValueError, EOFError, OSError):  # the child was stopped while sending
            return "it stopped before its result was complete"
    if data[:1] == b"E":
        return data[1:].decode("utf-8", "replace")
    if os.WIFSIGNALED(status):
        return f"it crashed, signal {os.WTERMSIG(status)}"
    return f"it stopped without a result, exit status {os.waitstatus_to_exitcode(status)}"


def _tetgen(V, F, max_volume, quality, src):
    # steinerleft -1: no cap on added points (the binding's default, 100000, stops a kitten
    # at ~610k tets whatever the volume bound; the work is bounded by max_tets beforehand)
    opts = {"order": 1, "quality": bool(quality), "quiet": True, "steinerleft": -1}
    if quality:
        opts["minratio"] = 1.5
    if max_volume is not None:
        opts["maxvolume"] = float(max_volume)
        opts["fixedvolume"] = True  # TetGen's -a switch; without it maxvolume is ignored
    if hasattr(os, "fork"):
        out = _tetgen_isolated(V, F, opts)
    else:  # no fork (Windows): in this process, one TetGen at a time (it changes the cwd)
        with _TETGEN_LOCK:
            try:
                out = _tetgen_run(V, F, opts)
            except Exception as exc:
                lines = str(exc).strip().splitlines()
                out = lines[0] if lines else type(exc).__name__
    if isinstance(out, str):
        raise InputError(
            f"TetGen could not tetrahedralise the surface ({out}){_SELF_INTERSECTION_HINT}", src
        )
    Vt, Tt = out
    if len(Tt) == 0:
        raise InputError("TetGen produced no tetrahedra (is the surface closed?)", src)
    return Vt, Tt
