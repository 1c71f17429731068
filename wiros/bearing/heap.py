"""Keep freed heap memory for reuse, so that batched estimation does not page-fault on every chunk.

The batched preprocessing and estimators allocate temporaries of a few MB per chunk of frames. glibc serves blocks
above its mmap threshold (128 KB, raised dynamically only after a free) with fresh mmap pages and returns heap tops
above its trim threshold to the kernel, so every chunk touches fresh pages again. On this 2-core VM a minor page
fault costs ~4 µs: measured 17-30 faults per frame in ``BearingPipeline.process_batch`` at 80 MHz 4x4, about a
third of its CPU time (bench/RESULTS.md "Batched bearing estimation"). :func:`retain_freed_memory` raises both
thresholds, so the temporaries come from memory the process already has; the cost is up to ``trim_threshold_bytes``
of freed memory kept by the process instead of returned. Like :func:`wiros.bearing.blas.limit_blas_threads`, a
process-wide setting for the entry points (CLI, nodes) to call at start-up; a no-op without glibc.
"""

from __future__ import annotations

import ctypes

_M_TRIM_THRESHOLD = -1          # glibc <malloc.h>
_M_MMAP_THRESHOLD = -3

DEFAULT_MMAP_THRESHOLD_BYTES = 16 << 20     # blocks up to this size come from the heap (largest temporary: ~5 MB)
DEFAULT_TRIM_THRESHOLD_BYTES = 64 << 20     # freed heap kept up to this size


def retain_freed_memory(mmap_threshold_bytes: int = DEFAULT_MMAP_THRESHOLD_BYTES,
                        trim_threshold_bytes: int = DEFAULT_TRIM_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds (``mallopt``) for this process; returns False where that is not
    possible (not glibc), and then changes nothing."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold_bytes)) == 1
    return bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold_bytes)) == 1 and ok)


__all__ = ["DEFAULT_MMAP_THRESHOLD_BYTES", "DEFAULT_TRIM_THRESHOLD_BYTES", "retain_freed_memory"]
