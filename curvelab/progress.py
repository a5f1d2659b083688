"""The one progress helper: a tqdm bar on stderr, or a plain iterator when disabled."""

from __future__ import annotations

import os
import sys

__all__ = ["progress"]


def progress(iterable=None, *, total=None, desc=None, enabled=None, **kw):
    """Wrap ``iterable`` in a progress bar on stderr.

    ``enabled=None`` shows the bar only when stderr is a terminal or ``CURVELAB_PROGRESS=1``.
    Extra keywords go to tqdm (``postfix=...``); when disabled the iterable is returned as is.
    """
    if enabled is None:
        enabled = os.environ.get("CURVELAB_PROGRESS") == "1" or sys.stderr.isatty()
    if not enabled:
        return iterable if iterable is not None else _NullBar()
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, leave=False, **kw)


class _NullBar:
    """Stands in for a manual tqdm bar (``update``, ``set_postfix``, ``close``)."""

    def update(self, n=1):
        pass

    def set_postfix(self, *a, **k):
        pass

    def set_description(self, *a, **k):
        pass

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
