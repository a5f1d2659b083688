"""Output files and folders, written so that nothing a user owns is lost.

Every file goes to a temporary name beside its target and is renamed into place
(:func:`atomic_write`); every output folder is built in a temporary folder beside its target and
swapped in only when the whole command succeeded (:func:`atomic_dir`). A failure, Ctrl-C,
SIGTERM or SIGHUP leaves neither a half-written file nor a temporary folder behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

from curvelab.errors import InputError

__all__ = [
    "MARKER",
    "atomic_dir",
    "atomic_write",
    "check_output_dir",
    "check_output_path",
    "folder_kind",
    "mark",
]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _parent_error(parent: Path, exc: OSError | None = None) -> InputError:
    why = f" ({exc.strerror or type(exc).__name__})" if exc is not None else ""
    return InputError(f"output folder {str(parent)!r} is not writable{why}")


def _make_parents(parent: Path) -> list[Path]:
    """Create missing ancestors of an output; return the ones created (deepest last)."""
    missing = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created = []
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            _remove_empty(created)
            raise _parent_error(d.parent, exc) from None
        created.append(d)
    return created


def _remove_empty(dirs: list[Path]) -> None:
    for d in reversed(dirs):
        with contextlib.suppress(OSError):
            d.rmdir()


MARKER = ".curvelab"  # JSON {"kind": ...} in every folder curvelab writes


def mark(folder, kind: str) -> None:
    """Write the marker that says curvelab wrote ``folder`` and what kind of folder it is (for
    folders nested in an output, e.g. the run inside a ``curvelab plan`` job)."""
    (Path(folder) / MARKER).write_text(json.dumps({"kind": kind}) + "\n")


def folder_kind(path) -> str | None:
    """The kind a curvelab-written folder declares in its marker, or ``None``."""
    marker = Path(path) / MARKER
    try:
        data = json.loads(marker.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    kind = data.get("kind") if isinstance(data, dict) else None
    return kind if isinstance(kind, str) else None


def _refuse_replace(path: Path, kind: str | None, inputs, overwrite: bool) -> None:
    """Raise unless replacing the existing folder ``path`` loses nothing the user owns."""
    real = path.resolve()
    for src in inputs:
        if src is None:
            continue
        s = Path(src).resolve()
        if real == s or real in s.parents:
            raise InputError(
                f"output folder {str(path)!r} holds this command's input {str(src)!r}; "
                "choose another --out"
            )
    cwd = Path.cwd().resolve()
    if real == cwd or real in cwd.parents or real == Path.home().resolve():
        raise InputError(f"output folder {str(path)!r} is the current or home folder or above it")
    if overwrite:
        return
    found = folder_kind(path)
    if found is None:
        raise InputError(
            f"output folder {str(path)!r} exists and was not written by curvelab; "
            "choose a new folder (or pass --overwrite to replace it)"
        )
    if kind is not None and found != kind:
        raise InputError(
            f"output folder {str(path)!r} holds a curvelab {found} folder, not a {kind} folder; "
            "choose another --out (or pass --overwrite)"
        )


def check_output_path(path) -> Path:
    """Refuse output names that normalise to something else (``X/.``, ``..``, ``''``)."""
    text = os.fspath(path)
    if not isinstance(text, str):
        text = os.fsdecode(text)
    stripped = text.rstrip("/")
    last = stripped.rsplit("/", 1)[-1] if stripped else ""
    if last in ("", ".", ".."):
        raise InputError(f"output folder {text!r}: give a folder name, not {last or text!r}")
    return Path(text)


def check_output_dir(path, *, kind: str | None = None, inputs=(), overwrite: bool = False) -> Path:
    """Every check :func:`atomic_dir` makes, done now and creating nothing: call it before a
    long computation so a bad ``--out`` fails at once. Returns ``path`` as a Path."""
    path = check_output_path(path)
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise InputError(f"output folder {str(path)!r} exists and is not a folder")
    if path.exists():
        _refuse_replace(path, kind, inputs, overwrite)
    p = path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise InputError(f"output folder {str(p)!r} is not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise _parent_error(p)
    return path


@contextlib.contextmanager
def atomic_dir(
    path, *, kind: str | None = None, inputs=(), overwrite: bool = False
) -> Iterator[Path]:
    """Create the output folder ``path`` atomically, replacing only what curvelab wrote.

    Yields a fresh temporary folder beside ``path`` (same parent, named ``.<name>.tmp-XXXX``)
    that already holds the marker file :data:`MARKER` with ``kind``. When the ``with`` block
    ends normally the temporary folder is renamed to ``path``. An existing folder at ``path`` is
    replaced only when its marker says curvelab wrote it (and, with ``kind``, the same kind of
    folder), or with ``overwrite``; never when it is or contains one of ``inputs``, the current
    folder or the home folder. When the block raises (or the process gets SIGINT/SIGTERM/SIGHUP,
    which the CLI turns into exceptions), the temporary folder and any parent folders this call
    created are removed and the exception propagates, so no partial output is left and the old
    folder is untouched.

    Parameters
    ----------
    path : str or os.PathLike
        The folder to create or replace.
    kind : str, optional
        What the folder is (``"run"``, ``"toolpath"``, ``"plan"``, ...), written to the marker.
    inputs : iterable of paths
        The command's input files and folders; the output may not be or contain any of them.
    overwrite : bool
        Replace an existing folder even when curvelab did not write it (never an input).

    Raises
    ------
    InputError
        When the name normalises away (``X/.``), the folder exists and may not be replaced, the
        parent cannot be created or written (checked with ``os.access`` and by creating the
        temporary folder, since ``os.access`` says yes to root), or ``path`` exists and is not
        a folder.

    Examples
    --------
    >>> with atomic_dir("out/kitten", kind="run") as tmp:  # doctest: +SKIP
    ...     (tmp / "summary.json").write_text("{}")
    """
    path = check_output_dir(path, kind=kind, inputs=inputs, overwrite=overwrite)
    parent = path.parent
    created = _make_parents(parent)
    if not os.access(parent, os.W_OK | os.X_OK):
        _remove_empty(created)
        raise _parent_error(parent)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=parent))
    except OSError as exc:
        _remove_empty(created)
        raise _parent_error(parent, exc) from None
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private (0700)
        mark(tmp, kind or "output")
        yield tmp
        _move_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(created)
        raise


def _move_into_place(tmp: Path, path: Path) -> None:
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise InputError(f"output folder {str(path)!r} exists and is not a folder")
    if not path.exists():
        os.rename(tmp, path)
        return
    # move the old folder aside under a fresh name (no placeholder folder to leave behind)
    old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:12]}"
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except OSError:
        os.rename(old, path)  # put the old folder back
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def _atomic_path(path) -> Iterator[Path]:
    """Yield a temporary file path beside ``path`` with the same suffix; rename on success."""
    path = Path(path)
    parent = path.parent
    if path.is_dir():
        raise InputError(f"output file {str(path)!r} is a folder")
    if parent.exists() and not parent.is_dir():
        raise InputError(f"output file {str(path)!r}: {str(parent)!r} is not a folder")
    if not parent.exists():
        raise InputError(f"output file {str(path)!r}: folder {str(parent)!r} does not exist")
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=parent)
    except OSError as exc:
        raise _parent_error(parent, exc) from None
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private (0600)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write(path, data: bytes | str | list[bytes]) -> Path:
    """Write ``data`` to ``path`` through a temporary file and :func:`os.replace`.

    ``str`` is written as UTF-8; a list of byte pieces is written piece by piece (a large file
    is then never held twice). The folder must exist. Returns ``Path(path)``.
    Raises :class:`InputError` when the folder does not exist or cannot be written.
    """
    _bytes = bytes | bytearray | memoryview
    if isinstance(data, str):
        data = [data.encode("utf-8")]
    elif isinstance(data, _bytes):
        data = [data]
    elif not (isinstance(data, list) and all(isinstance(d, _bytes) for d in data)):
        raise InputError(
            f"atomic_write: data must be bytes, str or a list of bytes, got {type(data).__name__}"
        )
    with _atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.writelines(data)
    return Path(path)
