"""How the core runs inside its host process: one BLAS thread, and a heap that keeps its memory.

**BLAS threads.** numpy's bundled OpenBLAS starts one thread per core for every matrix
product. The core's products are small ((8, 3) @ (3, B) in the tracer, pixel directions @ a
3-vector in the renderers): a second thread saves little or no wall time and spins the rest.
Measured on the project machine (idle, 2 cores): the S2 render at (0.5°, 2^19) took 4.9 CPU-s
for 3.3 s wall with two BLAS threads and 3.3 CPU-s for the same wall time with one; two bake
workers with two threads each ran four threads on two cores (+1.4 s wall, +2.3 CPU-s of a
16 s bake).

**Pages.** numpy asks for transparent huge pages on every large array; on a kernel that
compacts memory on such faults, a render's fresh temporaries stall there, so compute sections
turn the advice off (:func:`small_pages`).

**The heap.** glibc's malloc serves blocks above its mmap threshold (at most 32 MB) with fresh
mappings and returns them on free, so every large numpy temporary of a render (beam batches
of 25–100 MB) is faulted in page by page again: 0.4 million page faults and 1.5–2 s of system
time in a 6 CPU-s S4 render. Inside :func:`compute_section` the thresholds are raised so that
freed blocks stay in the heap and are reused; on leaving, the thresholds go back to glibc's
steady-state values and the heap is trimmed (the memory goes back to the host).

:func:`limit_blas_threads` sets the BLAS count for good (the bake's worker processes);
:func:`compute_section` (a context manager) and :func:`computes` (a decorator) set both for a
block and restore the host's settings afterwards (the renderers, the bake, Monte Carlo —
inside Blender or any other host process). Both are no-ops where the libraries are not found.
"""

from __future__ import annotations

from contextlib import contextmanager
import ctypes
import functools
import glob
import os
import re
import sys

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


@functools.lru_cache(maxsize=None)
def _thread_functions():
    """``(setter, getter)`` pairs of every loaded OpenBLAS (getter None if absent)."""
    pairs = []
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is None:
                continue
            setter.argtypes = [ctypes.c_int]
            setter.restype = None
            getter = getattr(lib, name.replace("set_num_threads", "get_num_threads"), None)
            if getter is not None:
                getter.argtypes = []
                getter.restype = ctypes.c_int
            pairs.append((setter, getter))
            break
    return tuple(pairs)


def limit_blas_threads(n_threads=1):
    """Set the thread count of every loaded OpenBLAS to ``n_threads``.

    Returns
    -------
    bool
        True if at least one library accepted the setting; False where numpy uses another
        BLAS or none was found (then nothing changes).
    """
    pairs = _thread_functions()
    for setter, _ in pairs:
        setter(int(n_threads))
    return bool(pairs)


@contextmanager
def one_blas_thread():
    """Run a block with one BLAS thread, then restore each library's previous count."""
    pairs = _thread_functions()
    before = [getter() if getter is not None else None for _, getter in pairs]
    for setter, _ in pairs:
        setter(1)
    try:
        yield
    finally:
        for (setter, _), n in zip(pairs, before):
            if n is not None and n > 0:
                setter(int(n))


#: glibc ``mallopt`` parameters and the values used inside a compute section: blocks up to
#: 1 GiB from the heap (glibc builds that refuse more than 32 MB get 32 MB), and the heap
#: trimmed only beyond 2 GiB of free memory at its top.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_SECTION_MMAP_THRESHOLD = 1 << 30
_SECTION_TRIM_THRESHOLD = (1 << 31) - 1
#: glibc's steady state for a process that has freed large blocks (its dynamic threshold
#: rises to DEFAULT_MMAP_THRESHOLD_MAX = 32 MB on 64-bit, the trim threshold to twice that).
_HOST_MMAP_THRESHOLD = 32 << 20
_HOST_TRIM_THRESHOLD = 64 << 20
#: A worker thread's malloc arena grows in heaps of at most 64 MB and unmaps a heap as soon as
#: it is free unless the top pad (glibc default 128 KiB) is at least about a heap: then freed
#: heaps stay mapped for the next batch (measured: a thread allocating 52 + 25 + 16 MB and
#: freeing them 20 times, 21 000 page faults per run with the default, 1 with 64 MB).
_M_TOP_PAD = -2
_SECTION_TOP_PAD = 64 << 20
_HOST_TOP_PAD = 128 << 10
_section_depth = 0


@functools.lru_cache(maxsize=None)
def _glibc():
    """glibc's ``mallopt`` and ``malloc_trim``, or None (another C library or platform)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        mallopt, trim = libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return None
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return mallopt, trim


@contextmanager
def retained_heap():
    """Run a block with freed large blocks kept in the heap (no page faults on reuse); then
    restore glibc's steady-state thresholds and give the free memory back. Nested blocks
    restore only at the outermost exit."""
    global _section_depth
    fns = _glibc()
    if fns is None:
        yield
        return
    mallopt, trim = fns
    if _section_depth == 0:
        if not mallopt(_M_MMAP_THRESHOLD, _SECTION_MMAP_THRESHOLD):
            mallopt(_M_MMAP_THRESHOLD, _HOST_MMAP_THRESHOLD)
        mallopt(_M_TRIM_THRESHOLD, _SECTION_TRIM_THRESHOLD)
        mallopt(_M_TOP_PAD, _SECTION_TOP_PAD)
    _section_depth += 1
    try:
        yield
    finally:
        _section_depth -= 1
        if _section_depth == 0:
            mallopt(_M_MMAP_THRESHOLD, _HOST_MMAP_THRESHOLD)
            mallopt(_M_TRIM_THRESHOLD, _HOST_TRIM_THRESHOLD)
            mallopt(_M_TOP_PAD, _HOST_TOP_PAD)
            trim(0)


@contextmanager
def compute_section():
    """One BLAS thread, a retained heap and numpy's huge-page advice off for the block (module
    docstring, :func:`small_pages`)."""
    with one_blas_thread(), retained_heap(), small_pages():
        yield


@contextmanager
def small_pages():
    """Run a block with numpy's transparent-huge-page advice off, then restore it.

    numpy asks the kernel for huge pages on every large array; where the kernel compacts
    memory on such faults (``defrag = madvise``, this machine's setting) a process that starts
    while memory is fragmented stalls in compaction: a fresh process reading the 0.25°
    aspect-3 table right after its bake took 1.0–1.4 s with the advice and 0.36 s without (and
    0.28 s with it once memory is unfragmented). The table reload takes the predictable one, and
    so does every compute section: S6's render makes hundreds of fresh large arrays, and with the
    advice the cone's fine-grid splat of its three channels took 1.41–1.57 s instead of
    0.62–0.99 s, the render 6.7–7.3 s wall instead of 6.2–6.7 (2026-12-24, alternating
    processes, 2 threads); S2 (0.5°, 2^19) and S3 (cone 0.5°) the same either way within noise.
    """
    setter = getattr(getattr(np.core, "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:
        yield
        return
    before = setter(False)
    try:
        yield
    finally:
        setter(before)


def computes(fn):
    """Decorator: run ``fn`` inside :func:`compute_section`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with compute_section():
            return fn(*args, **kwargs)

    return wrapper


# --- worker threads ------------------------------------------------------------------------------

#: Environment variable that caps the render's worker threads (a farm node shared by jobs).
THREADS_ENV = "HALO_ADDON_THREADS"


def default_threads():
    """Worker threads for a render: ``$HALO_ADDON_THREADS`` if set (≥ 1), else the cores this
    process may run on (its CPU affinity, which a farm's ``taskset`` or cgroup narrows)."""
    raw = os.environ.get(THREADS_ENV, "").strip()
    if raw:
        try:
            return max(1, int(raw))
        except ValueError:
            raise ValueError(f"{THREADS_ENV} must be a positive integer, got {raw!r}") from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def run_blocks(block, starts, threads=None, name="halo"):
    """``block(start)`` for every start of ``starts`` (blocks that write disjoint parts of their
    output), on up to ``threads`` threads (None: :func:`default_threads`), or here when one
    suffices. numpy's FFTs and ufuncs release the GIL, so blocks of rows use every core; the
    result does not depend on the count (each block is computed alone)."""
    starts = list(starts)
    n_threads = min(len(starts), default_threads() if threads is None else max(1, int(threads)))
    if n_threads > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(n_threads, thread_name_prefix=name) as pool:
            list(pool.map(block, starts))
    else:
        for start in starts:
            block(start)


class OrderedTasks:
    """Run pieces of work on worker threads and consume their results in submission order on
    the calling thread, per stream.

    ``submit(work, consume, stream)`` calls ``consume(work())``: with one thread at once, else
    ``work`` goes to the pool and ``consume`` runs once every earlier result of the same stream
    has been consumed (at most ``threads + 1`` results pending per stream, which bounds their
    memory). Streams are for consumers that touch disjoint accumulators: a long task of one
    (a cone node, ~1.6 s) does not hold back the short ones of another (a wavelength's lattice,
    ~0.15 s). Each accumulation so happens in one fixed order and a render is the same to the
    last bit whatever the thread count. numpy releases the GIL in its loops, takes and FFTs
    (measured on this machine, 2 cores idle, batches of 2^16: 1.7–1.9× with two threads) but
    not in ``ufunc.at`` (1.0×). Use as a context manager: leaving drains every stream (or, on
    an error, cancels what has not started and waits for what has).
    """

    def __init__(self, threads=None):
        self.threads = default_threads() if threads is None else max(1, int(threads))
        self._pool = None
        self._pending = {}  # stream -> [(future, consume), ...] in submission order

    def __enter__(self):
        if self.threads > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="halo")
        return self

    def submit(self, work, consume=None, stream=None):
        if self._pool is None:
            result = work()
            if consume is not None:
                consume(result)
            return
        queue = self._pending.setdefault(stream, [])
        queue.append((self._pool.submit(work), consume))
        while len(queue) > self.threads + 1:
            self._consume_one(queue)

    @staticmethod
    def _consume_one(queue):
        future, consume = queue.pop(0)
        result = future.result()
        if consume is not None:
            consume(result)

    def poll(self, stream=None):
        """Consume the results of ``stream`` that are ready, in order, without waiting; return
        how many of its pieces are still pending (0: all of it consumed)."""
        queue = self._pending.get(stream)
        if not queue:
            return 0
        while queue and queue[0][0].done():
            self._consume_one(queue)
        return len(queue)

    def drain(self, streams=None):
        """Consume every pending result (in order, stream by stream), or those of ``streams``."""
        for stream, queue in self._pending.items():
            if streams is not None and stream not in streams:
                continue
            while queue:
                self._consume_one(queue)

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self.drain()
        finally:
            if self._pool is not None:
                for queue in self._pending.values():
                    for future, _ in queue:
                        future.cancel()
                self._pending.clear()
                self._pool.shutdown(wait=True)
                self._pool = None
        return False
