"""What every folder format shares: the summary's kind and format version, JSON reading with
checked types, and NPZ reading that never unpickles."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from curvelab.errors import InputError

__all__ = ["read_summary", "stamp", "get", "read_npz", "to_json", "markdown_table"]


def stamp(kind: str, fmt: int) -> dict:
    """The two keys that open every summary: ``{"kind": kind, "format": fmt}``."""
    return {"kind": kind, "format": fmt}


def read_summary(path: Path, kind: str, fmt: int, *, what: str) -> dict:
    """Read ``path`` as a JSON object of ``kind`` with a format no newer than ``fmt``.

    A summary without ``kind`` (written before formats were versioned) is read as format 0.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"not a {what} (no {path.name})", str(path.parent))
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise InputError("not a text JSON file (binary content)", str(path)) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"unreadable JSON ({exc.msg} at line {exc.lineno})", str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", str(path)) from None
    if not isinstance(data, dict):
        raise InputError(f"expected a JSON object, got {type(data).__name__}", str(path))
    found = data.get("kind", kind)
    if found != kind:
        raise InputError(f"holds a curvelab {found!r} folder, not a {what}", str(path.parent))
    version = data.get("format", 0)
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        raise InputError(f"format: expected an integer, got {version!r}", str(path))
    if version > fmt:
        raise InputError(
            f"format {version} is newer than this curvelab reads ({fmt}); upgrade curvelab",
            str(path),
        )
    return data


def get(data: dict, dotted: str, types, default, src: str):
    """``data["a"]["b"]`` for ``dotted="a.b"``, type-checked; ``default`` when absent."""
    cur = data
    for key in dotted.split("."):
        if not isinstance(cur, dict):
            raise InputError(f"{dotted}: expected an object above {key!r}", src)
        if key not in cur:
            return default
        cur = cur[key]
    if cur is None and default is None:
        return None
    if isinstance(cur, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise InputError(f"{dotted}: expected {_names(types)}, got {cur!r}", src)
    if not isinstance(cur, types):
        raise InputError(f"{dotted}: expected {_names(types)}, got {type(cur).__name__}", src)
    return cur


def _names(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join(t.__name__ for t in types)


def read_npz(path: Path, required: dict[str, int], *, what: str) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz`` file, loaded without pickle, with the names and ranks required.

    Parameters
    ----------
    required : name -> number of dimensions
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(f"{what} lacks {path.name}", str(path.parent)) from None
    except (
        ValueError,
        OSError,
        zipfile.BadZipFile,
        zlib.error,
        EOFError,
        KeyError,
        TypeError,
    ) as exc:
        why = "holds Python objects" if "pickle" in str(exc) else "not a readable .npz file"
        raise InputError(why, str(path)) from None
    for name, ndim in required.items():
        if name not in data:
            raise InputError(f"array {name!r} missing", str(path))
        a = data[name]
        if a.ndim != ndim or a.dtype.kind not in "biuf":
            got = f"{a.dtype}{a.shape}"
            raise InputError(f"array {name!r}: expected {ndim}-d numbers, got {got}", str(path))
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise InputError(
                f"array {name!r}: {int((~np.isfinite(a)).sum())} values are not finite", str(path)
            )
    return data


def to_json(o):
    """``json.dumps(default=...)`` for numpy scalars and arrays."""
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def markdown_table(header, rows, *, right=None) -> str:
    """A Markdown table: ``header`` names, ``rows`` of cells (already formatted or numbers).

    ``right``: column indices aligned right (default every column but the first).
    """
    header = [str(h) for h in header]
    right = set(range(1, len(header))) if right is None else set(right)
    lines = ["| " + " | ".join(header) + " |"]
    lines.append("|" + "|".join("---:" if i in right else "---" for i in range(len(header))) + "|")
    for row in rows:
        lines.append("| " + " | ".join(_cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.1f}" if abs(v) >= 100 else f"{v:.4g}"
    return "" if v is None else str(v)
