"""3-D incidence tables: every outgoing beam for incident directions over the D6h fundamental domain.

This is the paper's intensity table (Furuta et al. 2011, §4.1) grown to any incident direction
(its own stated future work). For each node of a regular grid over polar angle θ ∈ [0°, 90°]
(from the c-axis) and azimuth φ ∈ [0°, 30°] (from face 0's normal) of the direction *towards*
the light — boundaries included, so that the exact symmetry planes (light perpendicular to the
c-axis, along a face normal or a vertex) are nodes — the table holds every beam the exact tracer
(:mod:`halo_addon.core.beams`) finds: its power fraction, its exit direction, the exit
direction's Jacobian w.r.t. (θ, φ) and the power's gradient (central differences between nodes
on the same face path, one-sided where the path switches off next door). Hexagonal symmetry
maps any incident direction into the domain (:func:`reduce_to_domain`).

Intensity ratio
    The paper's I(ω) is the concentration ``Δω / |L_out(ω + Δω) − L_out(ω)|``; in 3-D it is
    ``1 / |det ∂e/∂s|`` (incident solid angle over exit solid angle), which the stored Jacobians
    give per beam (:meth:`IncidenceTable.intensity_ratio`). The paper's eq. (1) prints an extra
    ``^-1`` that contradicts its own text ("zero up to 22°, maximum near 22°") and Fig. 9
    (DESIGN.md §2).
Validity at edges
    A path exists at a node or it does not; nothing is interpolated across a TIR or visibility
    edge. Paths switch on and off continuously in power (Fresnel T → 0 at the critical angle,
    apertures → 0 at visibility edges), and the gradient is one-sided at such an edge.
Normalisation
    Powers are fractions of the power the crystal intercepts from that direction; the
    intercepted cross-section (crystal of diameter 1) is stored per node. Per node,
    ``Σ power + truncated + pruned = 1``.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field, asdict, replace
import hashlib
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from contextlib import ExitStack

import numpy as np

from . import beams
from .beams import DEFAULT_REMAINDER_TOL, angle_tangents, direction_from_angles, trace_blocks
from .crystal import check_aspect
from .ice import check_refractive_index
from .runtime import computes, limit_blas_threads, small_pages

#: Beams below this power fraction are not stored (their power is reported as ``pruned``).
TABLE_PRUNE_TOL = 1e-5
#: Bump when the stored layout or the physics changes: cached tables are keyed by it.
TABLE_FORMAT_VERSION = 7
#: A beam whose direction is within this angle of the incident travel direction is the forward
#: beam (through parallel faces): left out of maps, reported as ``forward_fraction``. Far above
#: the float32 storage error of directions (~1e-7) and far below any real deviation.
FORWARD_ANGLE_RAD = 1e-5

_INT_FIELDS = ("path_id", "length", "entry_face", "exit_face", "node")


@dataclass(frozen=True)
class TableSpec:
    """The inputs of a table; equal specs give equal tables (the cache key)."""

    aspect: float
    refractive_index: float
    resolution_deg: float = 0.25
    max_internal: int | None = None
    prune_tol: float = TABLE_PRUNE_TOL
    remainder_tol: float = DEFAULT_REMAINDER_TOL

    def __post_init__(self):
        object.__setattr__(self, "aspect", check_aspect(self.aspect))
        object.__setattr__(self, "refractive_index", check_refractive_index(self.refractive_index))
        r = self.resolution_deg
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or not 0.0 < r <= 30.0:
            raise ValueError(f"resolution_deg must be in (0, 30], got {r!r}")
        object.__setattr__(self, "resolution_deg", float(r))

    @property
    def n_theta(self):
        """Nodes along θ (0° and 90° included)."""
        return max(1, int(round(90.0 / self.resolution_deg))) + 1

    @property
    def n_phi(self):
        """Nodes along φ (0° and 30° included)."""
        return max(1, int(round(30.0 / self.resolution_deg))) + 1

    def node_steps_rad(self):
        """Node spacing (dθ, dφ) in radians."""
        return _node_steps(self.n_theta, self.n_phi)

    def key(self):
        """Hex digest of the inputs, the table format version and the tracer's adaptive cap."""
        payload = {**asdict(self), "format": TABLE_FORMAT_VERSION}
        if self.max_internal is None:
            # The adaptive rule stops at this many internal reflections: part of the input.
            payload["adaptive_cap"] = beams.ADAPTIVE_MAX_INTERNAL
        payload = json.dumps(payload, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:24]


def forward_from_dots(e_dot_e, e_dot_s):
    """Forward beams, ``|e + s| < FORWARD_ANGLE_RAD``, from ``e·e`` and ``e·s`` per beam.

    ``|e + s|² = e·e + 1 + 2 e·s`` holds to float64 rounding (~1e-16) for the stored, not
    unit-rounded, direction e and the unit vector s towards the light: far below the
    threshold's square (1e-10).
    """
    return np.asarray(e_dot_e) + 1.0 + 2.0 * np.asarray(e_dot_s) < FORWARD_ANGLE_RAD**2


@dataclass(frozen=True)
class IncidenceTable:
    """A baked table (see module docstring). Beam arrays are sorted by node.

    Attributes
    ----------
    spec : TableSpec
    theta_rad, phi_rad : ndarray, shapes (nθ,), (nφ,)
        Node angles (regular, boundaries included); node index = ``i * nφ + j``. Node (i, j)
        stands for the cell of half-widths (dθ/2, dφ/2) around it, cut at the domain's edges.
    node_start : ndarray of int64, shape (nθ·nφ + 1,)
        Beams of node k are rows ``node_start[k]:node_start[k+1]``.
    cross_section, truncated, pruned, forward : ndarray, shape (nθ·nφ,)
        Intercepted area (diameter-1 crystal); untraced remainder; dropped beams; power of the
        forward beams (all fractions of the intercepted power).
    power : ndarray float32 (B,); direction float32 (B, 3); jacobian (B, 2, 3)
        (∂e/∂θ, ∂e/∂φ); power_grad (B, 2) (∂P/∂θ, ∂P/∂φ), per radian. A bake's jacobian and
        power_grad are float32; a table from :func:`load_table` or :func:`as_stored` holds
        them as float16 where they fit half's range (consumers convert what they gather), and
        its arrays are views of the decoded channels.
    path_id : uint32 (B,) into ``path_codes`` (int64, base-9 face digits);
    length : uint16 (B,) (the adaptive rule traces paths longer than 255 faces);
    entry_face, exit_face : uint8 (B,); forward : bool (B,)
    """

    spec: TableSpec
    theta_rad: np.ndarray
    phi_rad: np.ndarray
    node_start: np.ndarray
    cross_section: np.ndarray
    truncated: np.ndarray
    pruned: np.ndarray
    power: np.ndarray
    direction: np.ndarray
    jacobian: np.ndarray
    power_grad: np.ndarray
    path_id: np.ndarray
    length: np.ndarray
    entry_face: np.ndarray
    exit_face: np.ndarray
    path_codes: np.ndarray
    bake_seconds: float = 0.0
    stats: dict = field(default_factory=dict)
    #: Quantities derived from the (immutable) arrays, computed once per table object and kept
    #: with it (the beams' nodes, forward mask, the random law's deviation profile, ...).
    derived: dict = field(default_factory=dict, repr=False, compare=False)

    def cached(self, key, compute):
        """``compute()`` the first time ``key`` is asked for, the stored (read-only) result after."""
        if key not in self.derived:
            value = compute()
            for a in value if isinstance(value, tuple) else (value,):
                if isinstance(a, np.ndarray):
                    a.setflags(write=False)
            self.derived[key] = value
        return self.derived[key]

    @property
    def n_nodes(self):
        return self.node_start.size - 1

    @property
    def d_theta_rad(self):
        return _node_steps(self.theta_rad.size, self.phi_rad.size)[0]

    @property
    def d_phi_rad(self):
        return _node_steps(self.theta_rad.size, self.phi_rad.size)[1]

    def cell_bounds(self):
        """``(theta_lo, theta_hi, phi_lo, phi_hi)`` of every node's cell, each shape (nθ·nφ,)."""
        ht, hp = 0.5 * self.d_theta_rad, 0.5 * self.d_phi_rad
        t_lo = np.clip(self.theta_rad - ht, 0.0, math.pi / 2)
        t_hi = np.clip(self.theta_rad + ht, 0.0, math.pi / 2)
        p_lo = np.clip(self.phi_rad - hp, 0.0, math.pi / 6)
        p_hi = np.clip(self.phi_rad + hp, 0.0, math.pi / 6)
        n_p = self.phi_rad.size
        return (np.repeat(t_lo, n_p), np.repeat(t_hi, n_p), np.tile(p_lo, t_lo.size), np.tile(p_hi, t_lo.size))

    def nearest_node(self, theta_rad, phi_rad):
        """Node index and offsets (θ − θ_i, φ − φ_j) of domain angles (see :func:`reduce_to_domain`)."""
        i = np.clip(np.rint(theta_rad / self.d_theta_rad).astype(np.int64), 0, self.theta_rad.size - 1)
        j = np.clip(np.rint(phi_rad / self.d_phi_rad).astype(np.int64), 0, self.phi_rad.size - 1)
        return i * self.phi_rad.size + j, theta_rad - self.theta_rad[i], phi_rad - self.phi_rad[j]

    @property
    def node(self):
        """Node index of every beam, shape (B,) (read-only, kept with the table)."""
        return self.cached("node", lambda: np.repeat(np.arange(self.n_nodes), np.diff(self.node_start)))

    def node_directions(self):
        """Unit vectors towards the light at the nodes, shape (nθ·nφ, 3)."""
        t, p = np.meshgrid(self.theta_rad, self.phi_rad, indexing="ij")
        return direction_from_angles(t.ravel(), p.ravel())

    def forward_mask(self):
        """True for the forward beams (deviation < FORWARD_ANGLE_RAD), shape (B,) (read-only)."""
        def compute():
            s = self.node_directions()[self.node]
            e = self.direction.astype(np.float64)
            return forward_from_dots(np.einsum("bk,bk->b", e, e), np.einsum("bk,bk->b", s, e))

        return self.cached("forward_mask", compute)

    def forward_power(self):
        """Power of the forward beams per node, shape (nθ·nφ,)."""
        fwd = self.forward_mask()
        return np.bincount(self.node[fwd], weights=self.power[fwd].astype(np.float64), minlength=self.n_nodes)

    def intensity_ratio(self):
        """Concentration ``1 / |det ∂e/∂s|`` per beam (incident over exit solid angle), shape (B,).

        ∂s/∂(θ, φ) spans ``sin θ dθ dφ`` of incident solid angle; the exit patch spans
        ``|∂e/∂θ × ∂e/∂φ| dθ dφ``.
        """
        j = self.jacobian.astype(np.float64)
        exit_area = np.linalg.norm(np.cross(j[:, 0], j[:, 1]), axis=1)
        sin_theta = np.sin(self.theta_rad)[self.node // self.phi_rad.size]
        with np.errstate(divide="ignore"):
            return np.where(exit_area > 0.0, sin_theta / exit_area, np.inf)

    def energy_residual(self):
        """``1 − (Σ stored + pruned + truncated)`` per node (float32 storage: ~1e-7)."""
        total = np.bincount(self.node, weights=self.power.astype(np.float64), minlength=self.n_nodes)
        return 1.0 - (total + self.pruned + self.truncated)

    @property
    def nbytes(self):
        return int(sum(getattr(self, f).nbytes for f in _ARRAY_FIELDS))

    def summary(self):
        """Size, time and energy figures (what ``python -m halo_addon table`` prints)."""
        return {
            "aspect": self.spec.aspect,
            "refractive_index": self.spec.refractive_index,
            "resolution_deg": self.spec.resolution_deg,
            "directions": self.n_nodes,
            "beams": int(self.power.size),
            "beams_per_direction": float(self.power.size / max(self.n_nodes, 1)),
            "paths": int(self.path_codes.size),
            "bytes": self.nbytes,
            "bake_seconds": float(self.bake_seconds),
            "max_energy_residual": float(np.abs(self.stats.get("energy_residual_max", np.nan))),
            "max_truncated": float(self.truncated.max()),
            "directions_over_remainder_tol": int(np.count_nonzero(self.truncated >= self.spec.remainder_tol)),
            "mean_truncated": float(self.truncated.mean()),
            "max_pruned": float(self.pruned.max()),
            "mean_pruned": float(self.pruned.mean()),
            "prune_tol": self.spec.prune_tol,
            "remainder_tol": self.spec.remainder_tol,
            "max_internal": self.spec.max_internal,
            "max_internal_traced": int(self.stats.get("levels", -1)),
        }


_ARRAY_FIELDS = ("theta_rad", "phi_rad", "node_start", "cross_section", "truncated", "pruned", "power",
                 "direction", "jacobian", "power_grad", "path_id", "length", "entry_face", "exit_face",
                 "path_codes")


def _block_directions(theta_rad, phi_rad):
    """Directions towards the light at the nodes of θ rows ``theta_rad`` (row-major) and their
    (θ, φ) tangents."""
    t, p = np.meshgrid(theta_rad, phi_rad, indexing="ij")
    s = direction_from_angles(t.ravel(), p.ravel())
    return s, angle_tangents(s)


def _trace_row_blocks(spec, blocks, phi_rad, then=None):
    """Trace blocks of θ rows (an iterable of θ arrays, read lazily) with their deep tails joined
    (:func:`~halo_addon.core.beams.trace_blocks`); one :func:`_block_result` per block (passed
    through ``then(k, result)`` if given)."""
    rows = []
    then = (lambda k, result: result) if then is None else then

    def directions():
        for theta_rad in blocks:
            rows.append(theta_rad)
            yield _block_directions(theta_rad, phi_rad)

    return trace_blocks(spec.aspect, spec.refractive_index, directions(), max_internal=spec.max_internal,
                        remainder_tol=spec.remainder_tol, prune_tol=spec.prune_tol, exit_dtype=np.float32,
                        finish=lambda k, res: then(k, _block_result(spec, rows[k], phi_rad, res)))


#: The next block a bake worker takes (a shared counter, set in each worker process).
_claim = {}


def _init_worker(counter):
    limit_blas_threads()
    _claim["next"] = counter


def _trace_claimed(args):
    """A bake worker's job: take blocks of θ rows off the shared counter until none are left,
    tracing them as they come; ``(block index, result)`` per block taken, each block's arrays
    written to a file in ``spill_dir`` as soon as the block is done (:func:`_spill`)."""
    spec, row_blocks, phi_rad, spill_dir = args
    counter = _claim["next"]
    taken = []

    def blocks():
        while True:
            with counter.get_lock():
                k = counter.value
                counter.value += 1
            if k >= len(row_blocks):
                return
            taken.append(k)
            yield row_blocks[k]

    def spill(k, result):
        return _spill(result, os.path.join(spill_dir, f"block_{taken[k]}.bin"))

    return list(zip(taken, _trace_row_blocks(spec, blocks(), phi_rad, then=spill)))


@dataclass(frozen=True)
class _Spilled:
    """An array of a block result that a worker wrote to ``path`` at byte ``offset``."""

    path: str
    offset: int
    dtype: str
    shape: tuple

    def read_into(self, out):
        """Read the array into ``out`` (C-contiguous, this array's dtype and size)."""
        with open(self.path, "rb") as fh:
            fh.seek(self.offset)
            view = memoryview(out.reshape(-1).view(np.uint8))
            done = 0
            while done < view.nbytes:
                got = fh.readinto(view[done:])
                if not got:
                    raise OSError(f"{self.path}: truncated block file")
                done += got

    def load(self):
        out = np.empty(self.shape, dtype=self.dtype)
        self.read_into(out)
        return out


def _spill(result, path):
    """Write the arrays of a block result (:func:`_block_result`) to ``path``; the result with
    each array replaced by its :class:`_Spilled` place. A worker's results then reach the bake
    through the file system (tmpfs where there is one) instead of being pickled through a pipe
    at the end: measured on the project machine (other agents' load ≈ 1), that transfer of a
    0.25° aspect-3 table's beams took ≈ 1.6 s wall after the last block was traced."""
    out = {}
    offset = 0
    with open(path, "wb") as fh:
        for key, value in result.items():
            if isinstance(value, np.ndarray):
                a = np.ascontiguousarray(value)
                fh.write(memoryview(a.reshape(-1).view(np.uint8)))
                out[key] = _Spilled(path, offset, a.dtype.str, a.shape)
                offset += a.nbytes
            else:
                out[key] = value
    return out


def _field(result, key):
    """``result[key]`` as an array (read from its block file if spilled)."""
    value = result[key]
    return value.load() if isinstance(value, _Spilled) else value


def _concat(results, key):
    """The blocks' ``key`` arrays joined along the first axis (read straight into place from
    spilled blocks)."""
    out, tasks = _join_tasks(results, key, 1, release=False)
    for task in tasks:
        task()
    return out


def _join_tasks(results, key, n_tasks, release=True):
    """An empty array for the blocks' ``key`` arrays joined along the first axis, and up to
    ``n_tasks`` callables that fill it (runs of consecutive blocks of about equal size, for
    threads; with ``release``, each drops its blocks' in-memory copies as soon as they are in
    place)."""
    parts = [r[key] for r in results]
    first = parts[0]
    rows = np.cumsum([0] + [p.shape[0] for p in parts])
    out = np.empty((int(rows[-1]),) + tuple(first.shape[1:]), dtype=np.dtype(first.dtype))
    cuts = np.searchsorted(rows, np.linspace(0, rows[-1], max(1, n_tasks) + 1)[1:-1])
    bounds = [0] + sorted(set(int(c) for c in cuts) - {0, len(parts)}) + [len(parts)]

    def fill(lo, hi):
        def task():
            for k in range(lo, hi):
                p = results[k][key]
                dst = out[rows[k]:rows[k + 1]]
                if isinstance(p, _Spilled):
                    p.read_into(dst)
                else:
                    dst[...] = p
                    if release:
                        results[k][key] = None
        return task

    return out, [fill(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]


def _spill_dir():
    """A directory for the workers' block files: in RAM (``/dev/shm``) where there is one."""
    shm = "/dev/shm"
    base = shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else None
    return tempfile.TemporaryDirectory(prefix="halo_bake_", dir=base)


def _block_result(spec, theta_rad, phi_rad, res):
    """The arrays a block of θ rows adds to the table: beams in node order, by path code within
    a node (see :func:`bake_table`), and each node's beam count (the parent needs no beam's
    node: ``node_start`` is the counts' running sum)."""
    b = res.beams
    resid = res.energy_residual()
    # The tracer returns beams grouped by direction and by path code within one; sort only if
    # a future tracer does not.
    code, src = b.code, b.source
    order = slice(None)
    if src.size > 1:
        step = np.diff(src)
        if np.any(step < 0) or np.any((step == 0) & (code[1:] < code[:-1])):
            order = np.lexsort((code, src))
    # Path codes as ranks into this block's own sorted codes: the parent merges the short
    # lists instead of sorting every beam's code. Stored as float32 anyway: converted here,
    # halving the data sent back to the parent.
    if res.path_codes is not None and isinstance(order, slice):
        codes, local_id = res.path_codes, res.path_index  # the tracer's sort gave them
    else:
        codes, local_id = np.unique(code[order], return_inverse=True)
    power = b.power[order].astype(np.float32)
    # Power gradients within the block; the parent redoes ∂P/∂θ of its first and last rows,
    # whose θ neighbours lie in the next blocks.
    n_rows, n_p = theta_rad.size, phi_rad.size
    src = src[order]
    grad = _power_gradient(src, local_id, power, n_rows, n_p, codes.size, *spec.node_steps_rad())
    return {
        "node_count": np.bincount(src, minlength=n_rows * n_p), "power": power, "power_grad": grad,
        "direction": np.ascontiguousarray(b.direction[order], dtype=np.float32),
        "jacobian": np.ascontiguousarray(b.jacobian[order], dtype=np.float32),
        "codes": codes, "local_id": local_id.astype(np.int32), "length": b.length[order].astype(np.uint16),
        "entry": b.entry_face[order].astype(np.uint8), "exit": b.exit_face[order].astype(np.uint8),
        "cross": res.cross_section, "truncated": res.truncated, "pruned": res.pruned,
        "resid": float(np.abs(resid).max()), "levels": res.internal_reflections,
    }


#: Incident directions per trace call in a bake (throughput is flat from ≈ 1 500 to ≈ 3 000
#: directions per call on the project machine and falls off on either side).
BAKE_DIRECTIONS_PER_CALL = 2400


def default_workers():
    """Worker processes for a bake: both cores outside Blender, one inside it."""
    if "bpy" in sys.modules:
        return 1
    return max(1, min(os.cpu_count() or 1, 2))


@computes
def bake_table(spec, workers=None):
    """Trace every node of the table described by ``spec``.

    Parameters
    ----------
    spec : TableSpec
    workers : int, optional
        Processes to trace in (default :func:`default_workers`): each takes the next block of θ
        rows as it gets free and traces the deep tails of all its blocks together
        (:func:`~halo_addon.core.beams.trace_blocks`); the table is the same bit for bit
        whoever takes which block. Workers hand their blocks' arrays back through files in a
        temporary directory (``/dev/shm`` where it exists), removed before this returns.

    Returns
    -------
    IncidenceTable
    """
    t0 = time.perf_counter()
    workers = default_workers() if workers is None else max(1, int(workers))
    with ExitStack() as stack:
        # Without numpy's huge-page advice (its compute section, @computes; the workers inherit
        # it): where the kernel compacts memory to find huge pages (this machine: defrag =
        # madvise, memory shared with other jobs) first touches of the bake's arrays stalled in
        # the kernel. Measured on 0.25° aspect-3 bakes of this code (2 workers, load 3.6-4, 3
        # interleaved pairs): workers' system time 0.56-1.05 -> 0.46-0.48 s, the parent's
        # 0.22-1.10 -> 0.31-0.33 s, total CPU 21.6-23.6 -> 22.1-22.6 s (user time the same within
        # this machine's noise).
        table = _bake_blocks(spec, workers, stack)
    return replace(table, bake_seconds=time.perf_counter() - t0)


def _bake_blocks(spec, workers, stack):
    """:func:`bake_table`'s work; the workers' block files live as long as ``stack``."""
    n_t, n_p = spec.n_theta, spec.n_phi
    theta, phi = _grid(n_t, n_p)
    # Blocks of whole θ rows, about BAKE_DIRECTIONS_PER_CALL directions each and at least one
    # per worker: a level much larger than a block's runs out of cache and slows down more
    # than linearly (one 22 000-direction call took 1.7× as long as eight of 2 800). Each
    # worker takes the next block off a shared counter as it gets free (the blocks' costs
    # differ by 4×) and traces the deep tails of all its blocks together (trace_blocks: bit for
    # bit the blocks traced alone, so the table does not depend on who took which block).
    rows_per_call = max(1, BAKE_DIRECTIONS_PER_CALL // n_p)
    n_chunks = max(min(workers, n_t), -(-n_t // rows_per_call))
    row_sets = np.array_split(np.arange(n_t), n_chunks)
    row_blocks = [theta[rows] for rows in row_sets]
    if workers > 1:
        ctx = multiprocessing.get_context("fork")
        counter = ctx.Value("l", 0)
        spill_dir = stack.enter_context(_spill_dir())
        # One BLAS thread per worker: the workers already fill the cores.
        pool = stack.enter_context(ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                                       initargs=(counter,)))
        done = [pool.submit(_trace_claimed, (spec, row_blocks, phi, spill_dir)) for _ in range(workers)]
        results = [None] * len(row_blocks)
        for job in done:
            for k, res in job.result():
                results[k] = res
        # The workers exit while this process joins their blocks (the stack waits for them).
        pool.shutdown(wait=False)
    else:
        results = _trace_row_blocks(spec, row_blocks, phi)

    # Two threads join the beams' arrays (file reads and numpy copies release the GIL), the
    # power columns first (the edge rows below need them), the largest in halves so that both
    # threads finish together, while this one joins the path codes and nodes and redoes the
    # block-edge rows' ∂P/∂θ: the workers are done, so both cores are free.
    joined, tasks = {}, {}
    for key, n_tasks in (("power", 1), ("power_grad", 1), ("jacobian", 2), ("direction", 2), ("length", 1),
                         ("entry", 1), ("exit", 1)):
        joined[key], tasks[key] = _join_tasks(results, key, n_tasks)
    with ThreadPoolExecutor(max_workers=2) as threads:
        pending = {key: [threads.submit(task) for task in key_tasks] for key, key_tasks in tasks.items()}
        n_nodes = n_t * n_p
        cross = _concat(results, "cross")
        truncated = _concat(results, "truncated")
        pruned = _concat(results, "pruned")
        node_start = np.zeros(n_nodes + 1, dtype=np.int64)
        np.cumsum(_concat(results, "node_count"), out=node_start[1:])
        codes = [_field(r, "codes") for r in results]
        path_codes = np.unique(np.concatenate(codes))
        path_id = np.empty(int(node_start[-1]), dtype=np.uint32)
        for c, rows, r in zip(codes, row_sets, results):
            ids = path_id[node_start[rows[0] * n_p]:node_start[(rows[-1] + 1) * n_p]]
            np.searchsorted(path_codes, c).astype(np.uint32).take(_field(r, "local_id"), out=ids)
        for job in pending["power"] + pending["power_grad"]:
            job.result()
        power, grad = joined["power"], joined["power_grad"]
        # ∂P/∂θ on the rows next to a block boundary, from the neighbouring block's beams.
        edge_rows = sorted({int(rows[0]) for rows in row_sets if rows[0] > 0}
                           | {int(rows[-1]) for rows in row_sets if rows[-1] < n_t - 1})
        n_paths = path_codes.size
        node_ids = np.arange(n_nodes)
        for r in edge_rows:
            # The row's beams and their θ neighbours: rows r − 1 to r + 1 (beams sorted by node
            # and path, so the window's keys are sorted too).
            n_lo, n_hi = max(r - 1, 0) * n_p, min(r + 2, n_t) * n_p
            lo, hi = node_start[n_lo], node_start[n_hi]
            first, last = node_start[r * n_p] - lo, node_start[(r + 1) * n_p] - lo
            if last == first:
                continue
            node = np.repeat(node_ids[n_lo:n_hi], np.diff(node_start[n_lo:n_hi + 1]))
            key = node * n_paths + path_id[lo:hi]
            grad[lo + first:lo + last, 0] = _axis_gradient(key, power[lo:hi], np.arange(first, last),
                                                           n_p * n_paths, spec.node_steps_rad()[0], r > 0,
                                                           r < n_t - 1)
        for jobs in pending.values():
            for job in jobs:
                job.result()
    direction, jacobian = joined["direction"], joined["jacobian"]
    length, entry, exit_face = joined["length"], joined["entry"], joined["exit"]
    table = IncidenceTable(
        spec=spec, theta_rad=theta, phi_rad=phi, node_start=node_start, cross_section=cross,
        truncated=truncated, pruned=pruned, power=power,
        direction=direction, jacobian=jacobian, power_grad=grad, path_id=path_id,
        length=length, entry_face=entry, exit_face=exit_face,
        path_codes=path_codes.astype(np.int64),
        stats={"energy_residual_max": max(r["resid"] for r in results),
               "levels": max(r["levels"] for r in results)},
    )
    return table


def _node_steps(n_t, n_p):
    """Node spacing (dθ, dφ) in radians of the regular grid of :func:`_grid`."""
    return math.radians(90.0) / max(n_t - 1, 1), math.radians(30.0) / max(n_p - 1, 1)


def _grid(n_t, n_p):
    theta = np.linspace(0.0, math.radians(90.0), n_t) if n_t > 1 else np.array([math.radians(45.0)])
    phi = np.linspace(0.0, math.radians(30.0), n_p) if n_p > 1 else np.array([math.radians(15.0)])
    return theta, phi


def _power_gradient(node, path_id, power, n_t, n_p, n_paths, d_theta, d_phi):
    """∂P/∂θ and ∂P/∂φ per beam (float32, (B, 2)) from the same path at neighbouring nodes.

    Central differences where both neighbours carry the path, one-sided where one does (the
    path switches off between), zero where neither does; at the domain's edges one-sided.
    Beams must be sorted by (node, path id): a beam is the minus neighbour of its plus
    neighbour, found once per axis by key ``node · n_paths + path id`` — in a dense table of
    every key when it has at most :data:`DENSE_KEYS` entries, else by binary search of the
    (sorted) shifted keys.
    """
    key = node.astype(np.int64) * n_paths + path_id
    i, j = np.divmod(node, n_p)
    power = np.asarray(power, dtype=np.float32)
    grad = np.empty((power.size, 2), dtype=np.float32)
    n_keys = n_t * n_p * n_paths
    at = None
    if 0 < n_keys <= DENSE_KEYS:
        # Left unset where no beam has the key (filling it took 29 ms a block, more than the
        # lookups): a looked-up position counts only if the key found there is the one sought.
        at = np.empty(n_keys, dtype=np.int32 if key.size < 2**31 else np.int64)
        at[key] = np.arange(key.size)
    for axis, (shift, h, has_plus) in enumerate(((n_p * n_paths, d_theta, i < n_t - 1),
                                                 (n_paths, d_phi, j < n_p - 1))):
        if at is None:
            pos, fp = _neighbours(key, np.arange(key.size), shift, has_plus)
        else:
            pos, fp = _lookup(at, key, key + shift, has_plus)
        pp = np.where(fp, power.take(pos), power)
        fm = np.zeros(key.size, dtype=bool)
        pm = power.copy()
        linked = pos.compress(fp)
        fm[linked] = True
        pm[linked] = power.compress(fp)
        grad[:, axis] = _difference(pm, fm, pp, fp, h)
    return grad


#: Largest key table (entries, 4 bytes each) :func:`_power_gradient` fills to find neighbours
#: by lookup: a 0.25° bake block (2 300 nodes, 600-1 500 paths) has 1.4-3.5 million; the
#: lookup took 5 ms where two binary searches of its 480 000 keys took 33 ms.
DENSE_KEYS = 1 << 24


def _lookup(at, key, nb, exists):
    """As :func:`_neighbours` for the keys ``nb``, by lookup in ``at`` (the position of each of
    the distinct ``key``, ``0 <= key < at.size``; any value at the other entries)."""
    inside = (nb >= 0) & (nb < at.size)
    pos = at.take(np.clip(nb, 0, at.size - 1))
    np.clip(pos, 0, key.size - 1, out=pos)
    found = key.take(pos) == nb
    found &= exists
    found &= inside
    return pos, found


def _neighbours(key, sel, shift, exists):
    """Positions in the sorted ``key`` of the keys ``key[sel] + shift``, and whether found
    (and ``exists``)."""
    nb = key[sel] + shift
    pos = np.searchsorted(key, nb)
    np.minimum(pos, key.size - 1, out=pos)
    found = key.take(pos) == nb
    found &= exists
    return pos, found


def _difference(pm, fm, pp, fp, h):
    """``(pp − pm) / (h · (fm + fp))``, 0 where neither neighbour was found (float32)."""
    span = fm.astype(np.float32)
    span += fp
    span *= np.float32(h)
    g = np.subtract(pp, pm)
    np.divide(g, span, out=g, where=span > 0)
    g[span == 0] = 0.0
    return g


def _axis_gradient(key, power, sel, shift, h, has_minus, has_plus):
    """One column of :func:`_power_gradient` for the beams ``sel`` of the sorted ``key``.

    The neighbours of a beam along the axis have keys ``key ± shift``; ``has_minus``,
    ``has_plus`` (per selected beam) say whether those nodes exist.
    """
    own = power[sel]
    vals = []
    for sgn, exists in ((-1, has_minus), (1, has_plus)):
        pos, found = _neighbours(key, sel, sgn * shift, exists)
        # The neighbour's power, or the beam's own where the neighbour lacks the path: the
        # difference over the nodes actually used is then central, one-sided or zero.
        vals.append((np.where(found, power.take(pos), own), found))
    (pm, fm), (pp, fp) = vals
    return _difference(pm, fm, pp, fp, h)


# --- symmetry ---------------------------------------------------------------------------

def reduce_to_domain(towards_light):
    """Map crystal-frame directions into the fundamental domain θ ≤ 90°, 0 ≤ φ ≤ 30°.

    Returns
    -------
    theta_rad, phi_rad : ndarray, shape (N,)
        Angles in the domain.
    g : ndarray, shape (N, 3, 3)
        The symmetry (an element of D6h) with ``towards_light = g @ s_domain``; beams of the
        original direction are ``g @`` the domain beams.
    """
    s = np.asarray(towards_light, dtype=float)
    flip_z = s[:, 2] < 0.0
    z = np.abs(s[:, 2])
    phi = np.arctan2(s[:, 1], s[:, 0])  # (-π, π]
    sector = np.floor(phi / (math.pi / 3.0) + 0.5)  # nearest multiple of 60°
    local = phi - sector * (math.pi / 3.0)  # [-30°, 30°]
    mirror = local < 0.0
    phi_dom = np.abs(local)
    theta = np.arccos(np.clip(z, -1.0, 1.0))
    rot = sector * (math.pi / 3.0)
    c, sn = np.cos(rot), np.sin(rot)
    g = np.zeros((s.shape[0], 3, 3))
    # g = Rz(rot) · My^mirror · Mz^flip, with My: y → −y and Mz: z → −z.
    my = np.where(mirror, -1.0, 1.0)
    g[:, 0, 0] = c
    g[:, 0, 1] = -sn * my
    g[:, 1, 0] = sn
    g[:, 1, 1] = c * my
    g[:, 2, 2] = np.where(flip_z, -1.0, 1.0)
    return theta, phi_dom, g


# --- storage ----------------------------------------------------------------------------

#: Pixels per row of the stored images; every array lies flat along the rows of its channel.
#: Wide rows mean few scanline chunks for OpenEXR to walk: reading 235 MB of flat channels
#: took 0.35 s at 1024 pixels per row and 0.16 s at 16384 (65536: 0.15 s) on the project's
#: 2-core machine; the padding costs at most one row per array.
_EXR_WIDTH = 16384
#: Compression of cached tables. Reloading a 0.25° table (aspect 0.2, 4.5 M beams) on the
#: project's 2-core machine: uncompressed (164 MB) 0.19 s CPU, of which 0.06 s decoding; ZIP
#: (69 MB) 0.55 s. The cache trades disk for the ≤ 0.5 s reload target.
TABLE_COMPRESSION = "none"
#: Fields stored as IEEE half (binary16, relative rounding ≤ 2⁻¹¹) when every value's magnitude
#: is at most the largest finite half; otherwise, or if any is not finite, as float32. The
#: renderer multiplies them by offsets of at most half a cell: on the 0.25° aspect-0.2 table
#: (|J| up to 228) the rounding moves a beam by at most 1.3e-4 rad (0.03 cell, 3% of a 0.25°
#: pixel; power-weighted mean 1e-4 cell) and a linearised power by at most 8e-6.
_HALF_FIELDS = ("jacobian", "power_grad")
_HALF_MAX = float(np.finfo(np.float16).max)
_FACE_BLOCK = 1 << 18


def _as_words(a):
    """The bytes of ``a`` as little-endian uint32 words (int64/float64 give two per value)."""
    a = np.ascontiguousarray(a)
    return a.astype(a.dtype.newbyteorder("<"), copy=False).view(np.uint32).ravel()


def _half_ok(a):
    return bool(np.all(np.isfinite(a))) and (a.size == 0 or float(np.abs(a).max()) <= _HALF_MAX)


def _stored_precision(table):
    """``{field: "half" or "float"}`` for :data:`_HALF_FIELDS`: how :func:`save_table` stores them."""
    return {f: ("half" if _half_ok(getattr(table, f)) else "float") for f in _HALF_FIELDS}


def as_stored(table):
    """``table`` as :func:`load_table` returns it after :func:`save_table`: the fields stored as
    half (:data:`_HALF_FIELDS`) held as binary16, so a process that bakes a table and one that
    loads it render the same (a fresh 0.7° aspect-2 table's jacobian differed from its reload
    by up to 0.019, which moved the cone's S3 map by 0.02 %) and hold the same bytes."""
    rounded = {f: getattr(table, f).astype(np.float16)
               for f, kind in _stored_precision(table).items() if kind == "half"}
    return replace(table, derived={}, **rounded) if rounded else table


def _rows(values, n_values, dtype):
    """``values`` laid flat along rows :data:`_EXR_WIDTH` wide, zero-padded to ``n_values``."""
    height = max(1, -(-n_values // _EXR_WIDTH))
    out = np.zeros(height * _EXR_WIDTH, dtype=dtype)
    out[:values.size] = values
    return out.reshape(height, _EXR_WIDTH)


def save_table(path, table, compression=None):
    """Write ``table`` as a five-part scanline EXR (format :data:`TABLE_FORMAT_VERSION`).

    Parameters
    ----------
    path : str or os.PathLike
    table : IncidenceTable
    compression : str, optional
        An :data:`~halo_addon.core.exr_io.COMPRESSIONS` name; default
        :data:`TABLE_COMPRESSION` (none: fastest reload).

    Notes
    -----
    Every array lies flat, in C order, along the rows of images :data:`_EXR_WIDTH` wide
    (element i at row i // width, column i % width), one channel per array, so a reload hands
    out views of the decoded channels with no conversion or interleaving. Part ``beams`` (its
    header carries every ``halo.*`` attribute): ``beam.power`` (float32), ``beam.path_id``
    (uint32 bit patterns in a FLOAT channel). Part ``beams.direction``: ``beam.direction``,
    (B, 3) float32 (x, y, z per beam). Part ``beams.jacobian``: ``beam.jacobian``, (B, 2, 3)
    (∂e/∂θ, ∂e/∂φ per beam). Part ``beams.power_grad``: ``beam.power_grad``, (B, 2). These two
    are HALF, or FLOAT when a value is out of half's range, and load as such. Part ``index``:
    ``node.start`` (int64), ``node.cross_section``, ``node.truncated``, ``node.pruned``
    (float64), ``path.code`` (int64), ``path.faces`` (uint32, length | entry << 16 | exit <<
    24), each as little-endian 32-bit words in a FLOAT channel, so they round-trip exactly. A
    beam's length and faces come from its path; a table whose paths do not fix them also
    stores ``beam.faces`` in part ``beams``. The header records the spec (inputs), grid,
    layout, normalisation, units, precision and the code version.
    """
    from . import exr_io
    from .. import __version__

    n_beams, n_nodes, n_paths = int(table.power.size), int(table.n_nodes), int(table.path_codes.size)
    faces = (table.length.astype(np.uint32) | (table.entry_face.astype(np.uint32) << 16)
             | (table.exit_face.astype(np.uint32) << 24))
    path_id = table.path_id.astype(np.uint32)
    path_faces = np.zeros(n_paths, dtype=np.uint32)
    path_faces[path_id] = faces
    faces_by_path = bool(np.array_equal(path_faces[path_id], faces))

    index = {"node.start": table.node_start.astype(np.int64),
             "node.cross_section": table.cross_section.astype(np.float64),
             "node.truncated": table.truncated.astype(np.float64),
             "node.pruned": table.pruned.astype(np.float64),
             "path.code": table.path_codes.astype(np.int64),
             "path.faces": path_faces}
    index_words = {name: _as_words(a) for name, a in index.items()}
    longest = max(w.size for w in index_words.values())
    index_channels = {name: _rows(w.view(np.float32), longest, np.float32) for name, w in index_words.items()}

    def beams(values, dtype=np.float32):
        return _rows(values, n_beams, dtype)

    precision = _stored_precision(table)
    jac_t = np.float16 if precision["jacobian"] == "half" else np.float32
    grad_t = np.float16 if precision["power_grad"] == "half" else np.float32
    channels = {"beam.power": beams(table.power), "beam.path_id": beams(path_id.view(np.float32))}
    if not faces_by_path:
        channels["beam.faces"] = beams(faces.view(np.float32))
    flat = {"direction": (table.direction, np.float32), "jacobian": (table.jacobian, jac_t),
            "power_grad": (table.power_grad, grad_t)}
    flat_parts = {f"beams.{name}": ({f"beam.{name}": _rows(np.ascontiguousarray(a, dtype=t).reshape(-1), a.size, t)}, {})
                  for name, (a, t) in flat.items()}
    layout = {"beams": n_beams, "nodes": n_nodes, "paths": n_paths, "width": _EXR_WIDTH,
              "faces": "path.faces" if faces_by_path else "beam.faces",
              "index": {name: [a.dtype.name, int(a.size)] for name, a in index.items()}}
    header = {
        "halo.kind": "incidence_table",
        "halo.table.spec": json.dumps(asdict(table.spec), sort_keys=True),
        "halo.table.key": table.spec.key(),
        "halo.table.format": str(TABLE_FORMAT_VERSION),
        "halo.table.grid": json.dumps({"n_theta": int(table.theta_rad.size), "n_phi": int(table.phi_rad.size),
                                       "theta": "regular nodes over [0, 90] deg from the c-axis, ends included",
                                       "phi": "regular nodes over [0, 30] deg from face 0 towards +Y, ends included"}),
        "halo.table.layout": json.dumps(layout, sort_keys=True),
        "halo.table.normalisation": "beam.power: fraction of the power intercepted from that direction; "
                                    "per node sum(power) + truncated + pruned = 1; node.cross_section: "
                                    "intercepted area of a crystal of diameter 1",
        "halo.table.units": "angles rad; beam.direction: unit travel direction, crystal frame, (x, y, z) per beam; "
                            "beam.jacobian: (d(direction)/d(theta), d(direction)/d(phi)) per beam, per rad; "
                            "beam.power_grad: (d(power)/d(theta), d(power)/d(phi)) per beam, per rad",
        "halo.table.precision": json.dumps({"beam.jacobian": precision["jacobian"],
                                            "beam.power_grad": precision["power_grad"],
                                            "beam.direction": "float", "beam.power": "float",
                                            "index": "exact"}, sort_keys=True),
        "halo.table.integers": "beam.path_id, beam.faces and every channel of part 'index': little-endian "
                               "uint32 words as bit patterns in FLOAT channels (int64/float64: two words per "
                               "value; dtype and count in halo.table.layout 'index'); faces = length | "
                               "entry << 16 | exit << 24; every array flat in C order, element i at row "
                               "i // width, column i % width",
        "halo.table.stats": json.dumps({"bake_seconds": table.bake_seconds, **table.stats}),
        "halo.code_version": __version__,
    }
    exr_io.write_exr_parts(path, {"beams": (channels, header), **flat_parts, "index": (index_channels, {})},
                           compression=compression or TABLE_COMPRESSION)


def load_table(path):
    """Read a table written by :func:`save_table`.

    Per-beam arrays are C-contiguous views of the decoded channels (direction, power, path
    ids, jacobian, power_grad); jacobian and power_grad keep their stored precision (float16
    where :func:`save_table` could store them as half), as :func:`as_stored` gives a bake.

    Raises
    ------
    OSError, ValueError, KeyError
        Not a readable table of this format (:class:`TableCache` rebuilds such files).
    """
    with small_pages():
        return _read_table(path)


def _read_table(path):
    from . import exr_io

    parts = exr_io.read_exr_parts(path)
    channels, header = parts["beams"]
    if header.get("halo.kind") != "incidence_table":
        raise ValueError(f"{path} is not a halo incidence table")
    if header.get("halo.table.format") != str(TABLE_FORMAT_VERSION):
        raise ValueError(f"{path} has table format {header.get('halo.table.format')}, expected {TABLE_FORMAT_VERSION}")
    index_channels, _ = parts["index"]
    layout = json.loads(header["halo.table.layout"])
    n_beams, n_nodes, n_paths = int(layout["beams"]), int(layout["nodes"]), int(layout["paths"])

    def beam(name, shape=()):
        """Channel ``name`` (``beam.<field>``) as (B, *shape): per-beam vectors have a part of their own."""
        size = n_beams * math.prod(shape)
        a = (parts["beams." + name[len("beam."):]][0] if shape else channels)[name]
        if a.ndim != 2 or a.size < size:
            raise ValueError(f"{path}: channel {name!r} has shape {a.shape}, too small for {n_beams} beams")
        return a.reshape(-1)[:size].reshape(n_beams, *shape)

    def index(name):
        dtype, count = layout["index"][name]
        dtype = np.dtype(dtype).newbyteorder("<")
        words = index_channels[name].reshape(-1).view(np.uint32)
        n_words = count * dtype.itemsize // 4
        if n_words > words.size:
            raise ValueError(f"{path}: channel {name!r} is too small for {count} values")
        return words[:n_words].view(dtype).astype(dtype.newbyteorder("="))

    spec = TableSpec(**json.loads(header["halo.table.spec"]))
    grid = json.loads(header["halo.table.grid"])
    n_t, n_p = grid["n_theta"], grid["n_phi"]
    node_start = index("node.start")
    path_codes = index("path.code")
    path_id = beam("beam.path_id").view(np.uint32)
    if (n_t * n_p != n_nodes or node_start.size != n_nodes + 1 or node_start[0] != 0 or node_start[-1] != n_beams
            or np.any(np.diff(node_start) < 0) or path_codes.size != n_paths
            or (n_beams and int(path_id.max()) >= n_paths)):
        raise ValueError(f"{path}: inconsistent table layout")
    length = np.empty(n_beams, dtype=np.uint16)
    entry, exit_ = (np.empty(n_beams, dtype=np.uint8) for _ in range(2))
    per_beam = layout["faces"] == "beam.faces"
    faces = beam("beam.faces").view(np.uint32) if per_beam else index("path.faces")
    # Blocks of beams keep the lookup's temporaries small (fresh memory is slow to touch here).
    for lo in range(0, n_beams, _FACE_BLOCK):
        sl = slice(lo, lo + _FACE_BLOCK)
        f = faces[sl] if per_beam else np.take(faces, path_id[sl])
        f = f.astype("<u4", copy=False)
        length[sl] = f.view("<u2")[0::2]
        f = f.view(np.uint8).reshape(-1, 4)
        entry[sl], exit_[sl] = f[:, 2], f[:, 3]
    theta, phi = _grid(n_t, n_p)
    stats = json.loads(header.get("halo.table.stats", "{}"))
    return IncidenceTable(
        spec=spec, theta_rad=theta, phi_rad=phi, node_start=node_start,
        cross_section=index("node.cross_section"), truncated=index("node.truncated"), pruned=index("node.pruned"),
        power=beam("beam.power"), direction=beam("beam.direction", (3,)),
        jacobian=beam("beam.jacobian", (2, 3)), power_grad=beam("beam.power_grad", (2,)), path_id=path_id,
        length=length, entry_face=entry, exit_face=exit_, path_codes=path_codes,
        bake_seconds=float(stats.pop("bake_seconds", 0.0)), stats=stats,
    )


def default_cache_dir():
    """``$HALO_CACHE_DIR``, else ``~/.cache/halo_addon/tables`` (Blender passes its own folder)."""
    root = os.environ.get("HALO_CACHE_DIR")
    if root:
        return root
    return os.path.join(os.path.expanduser("~"), ".cache", "halo_addon", "tables")


#: Cache folders whose tables of other formats this process has removed (TableCache.remove_other_formats).
_CHECKED_FORMATS = set()


class TableCache:
    """Tables on disk keyed by their inputs (:meth:`TableSpec.key`), plus an in-memory layer."""

    def __init__(self, root=None, workers=None, compression=None):
        self.root = root or default_cache_dir()
        self.workers = workers
        self.compression = compression or TABLE_COMPRESSION  # "zip": 2.4x smaller, 2.8x slower to reload
        self._memory = {}
        self._derived = {}

    def path_for(self, spec):
        return os.path.join(self.root, f"table_{spec.key()}.exr")

    def remove_other_formats(self):
        """Delete the cache's tables of other :data:`TABLE_FORMAT_VERSION` s (no version of this
        code can read them, and a 0.25° table holds 170–240 MB); unreadable files are left.
        Called before the first save per cache folder and process: an upgrade frees the disk
        of the tables it obsoletes. Returns the paths removed."""
        removed = []
        try:
            names = sorted(os.listdir(self.root))
        except OSError:
            return removed
        from . import exr_io

        for name in names:
            if not (name.startswith("table_") and name.endswith(".exr")):
                continue
            path = os.path.join(self.root, name)
            try:
                header = exr_io.read_exr_header(path)
            except (OSError, ValueError, ImportError):
                continue
            if header.get("halo.kind") == "incidence_table" and header.get("halo.table.format") != str(TABLE_FORMAT_VERSION):
                try:
                    os.remove(path)
                    removed.append(path)
                except OSError:
                    pass
        return removed

    def derived_path(self, spec, name, params):
        """File of :meth:`derived` data: ``derived_<digest>.npz`` beside the tables."""
        payload = json.dumps({"table": spec.key(), "name": str(name), "params": params}, sort_keys=True)
        return os.path.join(self.root, f"derived_{hashlib.sha256(payload.encode()).hexdigest()[:24]}.npz")

    def derived(self, spec, name, params, compute):
        """Return ``(arrays, hit)``: ``compute(table)`` — a tuple of arrays — for the table of
        ``spec``, kept in memory and on disk by the table's key, ``name`` and ``params`` (a
        JSON-able dict that must name everything else the result depends on, a version of the
        computation included).

        A render that needs no more of a table than this (the radial profile of randomly
        oriented crystals: a few kB) then neither loads nor keeps the table: on a miss the
        table comes from memory or disk, else is baked, and is not saved or kept unless it was
        already (so a finer table for such a population costs its bake once, not its disk and
        memory). A broken or foreign file is recomputed.
        """
        key = (spec.key(), str(name), json.dumps(params, sort_keys=True))
        if key in self._derived:
            return self._derived[key], True
        path = self.derived_path(spec, name, params)
        arrays = None
        if os.path.exists(path):
            try:
                with np.load(path, allow_pickle=False) as f:
                    if str(f["_key"]) == "|".join(key):
                        arrays = tuple(f[f"a{i}"] for i in range(int(f["_count"])))
            except (OSError, ValueError, KeyError, TypeError, EOFError):
                arrays = None
        hit = arrays is not None
        if arrays is None:
            table = self._memory.get(spec.key())
            if table is None:
                table = self._stored(spec)
            if table is None:
                table = as_stored(bake_table(spec, workers=self.workers))
            arrays = tuple(np.asarray(a) for a in compute(table))
            try:
                os.makedirs(self.root, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=".derived-", suffix=".npz", dir=self.root)
                try:
                    with os.fdopen(fd, "wb") as f:
                        np.savez(f, _key=np.array("|".join(key)), _count=np.array(len(arrays)),
                                 **{f"a{i}": a for i, a in enumerate(arrays)})
                    os.replace(tmp, path)
                finally:
                    if os.path.exists(tmp):
                        os.remove(tmp)
            except OSError:
                pass  # a read-only cache still renders
        self._derived[key] = arrays
        return arrays, hit

    def _stored(self, spec):
        """The table of ``spec`` from its file, or None: none there, or one that is stale or
        broken (rebuilt by the caller), or another table under this name (a key collision or a
        copied file)."""
        path = self.path_for(spec)
        if not os.path.exists(path):
            return None
        try:
            table = load_table(path)
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return table if table.spec == spec else None

    def get(self, spec):
        """Return ``(table, hit)``: loaded from memory or disk, else baked and saved."""
        key = spec.key()
        if key in self._memory:
            return self._memory[key], True
        path = self.path_for(spec)
        table = self._stored(spec)
        hit = table is not None
        if table is None:
            table = bake_table(spec, workers=self.workers)
            os.makedirs(self.root, exist_ok=True)
            root = os.path.abspath(self.root)
            if root not in _CHECKED_FORMATS:
                _CHECKED_FORMATS.add(root)
                self.remove_other_formats()
            save_table(path, table, compression=self.compression)
            table = as_stored(table)  # a bake renders as its reload will
        self._memory[key] = table
        return table, hit

