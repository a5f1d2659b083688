"""Output files and folders, written so that nothing a user owns is lost.

Every file goes to a temporary name beside its target and is renamed into place
(:func:`atomic_write`); every output folder is built in a temporary folder beside its target and
swapped in only when the whole command succeeded (:func:`atomic_dir`). A failure, Ctrl-C,
SIGTERM or SIGHUP leaves neither a half-written file nor a temporary folder behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from curvelab.errors import InputError

__all__ = ["atomic_dir", "atomic_write"]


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


@contextlib.contextmanager
def atomic_dir(path) -> Iterator[Path]:
    """Create the output folder ``path`` atomically.

    Yields a fresh temporary folder beside ``path`` (same parent, named ``.<name>.tmp-XXXX``).
    When the ``with`` block ends normally the temporary folder is renamed to ``path``; an
    existing folder at ``path`` is replaced (moved aside, the new one moved in, the old one
    deleted). When the block raises, the temporary folder (and any parent folders this call
    created) is removed and the exception propagates, so no partial output is left.

    Parameters
    ----------
    path : str or os.PathLike
        The folder to create or replace.

    Raises
    ------
    InputError
        When the parent cannot be created or written (checked with ``os.access`` and by creating
        the temporary folder, since ``os.access`` says yes to root), or ``path`` exists and is
        not a folder.

    Examples
    --------
    >>> with atomic_dir("out/kitten") as tmp:  # doctest: +SKIP
    ...     (tmp / "summary.json").write_text("{}")
    """
    path = Path(path)
    if path.name in ("", ".", ".."):
        raise InputError(f"output folder {str(path)!r}: give a folder name, not {path.name!r}")
    parent = path.parent
    if path.exists() and not path.is_dir():
        raise InputError(f"output folder {str(path)!r} exists and is not a folder")
    if parent.exists() and not parent.is_dir():
        raise InputError(f"output folder {str(parent)!r} is not a folder")
    created = _make_parents(parent)
    if not os.access(parent, os.W_OK | os.X_OK):
        _remove_empty(created)
        raise _parent_error(parent)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=parent))
    except OSError as exc:
        _remove_empty(created)
        raise _parent_error(parent, exc) from None
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private (0700)
    try:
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
    old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
    os.rename(path, old / path.name)
    try:
        os.rename(tmp, path)
    except OSError:
        os.rename(old / path.name, path)  # put the old folder back
        old.rmdir()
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


def atomic_write(path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file and :func:`os.replace`.

    ``str`` is written as UTF-8. The folder must exist. Returns ``Path(path)``.
    Raises :class:`InputError` when the folder does not exist or cannot be written.
    """
    if isinstance(data, str):
        data = data.encode("utf-8")
    elif not isinstance(data, bytes | bytearray | memoryview):
        raise InputError(f"atomic_write: data must be bytes or str, got {type(data).__name__}")
    with _atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)
