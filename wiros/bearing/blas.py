"""Keep the BLAS library single-threaded for the bearing estimators.

Their matrix products are small (a few hundred by a few hundred); a multi-threaded OpenBLAS gains nothing on them and,
on a loaded 2-core machine, its spinning threads made ``wiros bearings`` ~10x slower (measured: 29 ms vs 0.5 ms per
frame for full_svd). The environment variable ``OPENBLAS_NUM_THREADS`` only works before numpy is imported, so the
CLIs and the node call :func:`limit_blas_threads` at start-up instead (no new dependency: ctypes on the library numpy
already loaded).
"""

from __future__ import annotations

import ctypes

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
            "openblas_set_num_threads")


def _loaded_blas_paths() -> list[str]:
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    return sorted(paths)


def limit_blas_threads(n: int = 1) -> bool:
    """Set the number of OpenBLAS threads of the loaded numpy; returns False when it cannot be done (no effect)."""
    import numpy  # noqa: F401  (make sure numpy's BLAS is loaded)

    for path in _loaded_blas_paths():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SYMBOLS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(int(n)))
                return True
    return False


__all__ = ["limit_blas_threads"]
