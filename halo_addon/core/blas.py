"""One BLAS thread per process, for the bake's worker processes.

numpy's bundled OpenBLAS starts one thread per core for every matrix product. The tracer's
products are small ((8, 3) @ (3, B)): on the project machine a second thread saves at most
half of a product's wall time and spins the rest, so two bake workers with two BLAS threads
each ran four threads on two cores (1.4 s of a 16 s bake, 2.3 CPU-s). Each worker calls
:func:`limit_blas_threads` once; nothing else changes the process's BLAS.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re

import numpy as np

#: Names of OpenBLAS's thread setter in the builds numpy ships (64-bit-integer builds add a
#: suffix) and in a system OpenBLAS.
_SETTERS = ("openblas_set_num_threads64_", "scipy_openblas_set_num_threads64_",
            "openblas_set_num_threads", "scipy_openblas_set_num_threads")


def _openblas_libraries():
    """Paths of the OpenBLAS libraries loaded in this process (Linux), else numpy's bundled ones."""
    paths = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            paths = re.findall(r"(/\S*openblas\S*\.so[\w.]*)", fh.read())
    except OSError:
        pass
    if not paths:
        root = os.path.dirname(os.path.dirname(np.__file__))
        for pattern in ("numpy.libs/*openblas*", "numpy/.dylibs/*openblas*", "numpy/.libs/*openblas*"):
            paths += glob.glob(os.path.join(root, pattern))
    return list(dict.fromkeys(paths))


def limit_blas_threads(n_threads=1):
    """Set the thread count of every loaded OpenBLAS to ``n_threads``.

    Returns
    -------
    bool
        True if at least one library accepted the setting; False where numpy uses another
        BLAS or none was found (then nothing changes).
    """
    done = False
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter.argtypes = [ctypes.c_int]
                setter.restype = None
                setter(int(n_threads))
                done = True
                break
    return done
