"""One BLAS thread around many small matrix products.

OpenBLAS splits even an 80 x 80 product over all its threads; on a machine whose cores are
busy with other work the threads then spend far longer waiting on each other than
multiplying (measured on the 2-core development machine under a load of 5: SciPy's
``expm`` of one chain's 81 x 81 matrix took 0.53 s with the default threads, 0.46 ms with
one). :func:`single_blas_thread` sets every OpenBLAS loaded in the process (NumPy's and
SciPy's each bring one) to one thread for the duration of a block and restores the
counts after. Another BLAS (MKL, Accelerate), or a platform without ``/proc/self/maps``,
is left as it is. Results may differ in the last bits from a threaded run (a product split
over threads sums in another order), never by more.
"""
from __future__ import annotations

import contextlib
import ctypes
import threading

# The entry points of each OpenBLAS build: plain, 64-bit integer, SciPy's and NumPy's
# prefixed wheels (the names threadpoolctl looks for).
_PREFIXES = ("openblas", "scipy_openblas")
_SUFFIXES = ("", "64_")
_LOCK = threading.Lock()


def _loaded_openblas() -> list[tuple]:
    """``(get_num_threads, set_num_threads)`` of every OpenBLAS mapped into the process."""
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f
                            if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)   # already loaded: the same handle, nothing loaded anew
        except OSError:
            continue
        for prefix in _PREFIXES:
            for suffix in _SUFFIXES:
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                    out.append((get, put))
    return out


@contextlib.contextmanager
def single_blas_thread():
    """Run the block with each loaded OpenBLAS on one thread; the thread counts before are
    restored after."""
    with _LOCK:
        libs = _loaded_openblas()
        before = [get() for get, _ in libs]
        for _, put in libs:
            put(1)
    try:
        yield
    finally:
        with _LOCK:
            for (_, put), n in zip(libs, before):
                put(n)
