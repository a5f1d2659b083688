"""The ``curvelab`` command line: the same pipeline as the notebooks, headless.

Each stage registers its subcommands from its own module (``curvelab.cli.<stage>``) through
``register(subparsers)``; a handler is ``func(args) -> int``. Bad input raises
:class:`~curvelab.errors.InputError`; :func:`main` prints it on one line and exits with 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys

from curvelab import __version__
from curvelab.errors import CurvelabError

__all__ = ["main", "build_parser"]

STAGES = ("slice", "metrics", "optimize", "toolpath", "robot", "plan", "figures")
EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="curvelab",
        description="Support-free multi-axis 3D printing with RBF-weighted curved layers.",
    )
    parser.add_argument("--version", action="version", version=f"curvelab {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for stage in STAGES:
        try:
            module = importlib.import_module(f"curvelab.cli.{stage}")
        except ModuleNotFoundError as exc:  # a stage not built yet
            if exc.name != f"curvelab.cli.{stage}":
                raise
            continue
        module.register(sub)
    return parser


def _terminate(signum, frame):
    # SIGTERM (timeout, kill) and SIGHUP (closed terminal) unwind like Ctrl-C, so every
    # ``with atomic_dir(...)`` removes its temporary folder on the way out.
    raise SystemExit(128 + signum)


def _reuse_freed_memory() -> bool:
    """Ask glibc to keep freed buffers up to 32 MB (and 1 GB of free heap top) for reuse.

    By default a freed numpy buffer over 128 KB goes back to the kernel and the next one is
    faulted in again page by page; a 600k-tet slice spends 4-9 s of its ~20 s in the kernel
    that way on the 2-core VM. With the buffers reused the median went 19.9 -> 17.8 s (3 runs
    each, same machine). A no-op where glibc's ``mallopt`` is missing. True when both are set.
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>
    ok = mallopt(M_MMAP_THRESHOLD, 32 << 20)  # glibc's largest allowed value; 0 = refused
    return bool(ok) and bool(mallopt(M_TRIM_THRESHOLD, 1 << 30))


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # the real command line, not a test calling main() in-process
        _reuse_freed_memory()
    for sig in (signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, _terminate)
        except (ValueError, OSError):  # not the main thread (tests calling main() in a thread)
            pass
    from curvelab.cli.common import join_up_values

    parser = build_parser()
    args = parser.parse_args(join_up_values(sys.argv[1:] if argv is None else list(argv)))
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except CurvelabError as exc:
        print(f"curvelab: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (FileNotFoundError, IsADirectoryError, PermissionError, NotADirectoryError) as exc:
        name = exc.filename or ""
        print(f"curvelab: error: {name}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # e.g. a file name too long for the file system
        name = exc.filename or ""
        print(f"curvelab: error: {name}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("curvelab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
