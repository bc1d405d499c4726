"""The one place that imports numba: ``njit`` and ``HAVE_NUMBA`` for every compiled kernel.

Compiled kernels are cached on disk (``cache=True``). Without numba, or with
``GRAYCAL_NO_NUMBA=1`` in the environment, ``njit`` returns the function unchanged and
``HAVE_NUMBA`` is False, so callers take their plain-numpy twin.
"""

from __future__ import annotations

import os

try:  # pragma: no cover - exercised when numba is installed
    if os.environ.get("GRAYCAL_NO_NUMBA"):
        raise ImportError
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        """Stand-in decorator: the function itself (plain Python/numpy)."""

        def wrap(f):
            return f

        return wrap if not (args and callable(args[0])) else args[0]


__all__ = ["HAVE_NUMBA", "njit"]
