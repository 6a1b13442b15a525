"""Exact beam tracing through a hexagonal ice prism, vectorised over incident directions.

A parallel beam from direction ``s`` (towards the light, crystal frame) lights the faces with
``n·s > 0``. Each lit face reflects part of its beam externally and refracts the rest inside.
Inside, a beam is a convex polygon on the face it last met, travelling along ``t``; the part
that reaches face j is found exactly by projecting the polygon along ``t`` onto face j's plane
and clipping it with face j's edges (a convex crystal: the back faces tile the beam's
shadow). At face j the Fresnel split sends ``1 − R`` out (refracted; nothing at total
internal reflection) and ``R`` back inside as a new polygon beam. Power fractions are exact
ratios of cross-sections (area·|cos|), never counts of random entry points.

Polygons live in 2-D coordinates of their face (:class:`_FaceFrames`): prism faces are
axis-aligned rectangles there and basal faces hexagons bounded by ``|p|, |q|, |q − p|``, so
every edge test compares a coordinate range with a constant, and carrying a polygon to another
face's plane is one affine 2-D map per (beam, face) pair. Per reflection level all beams and
all candidate faces go in one batch (the three prism faces around the one the beam most nearly
faces, plus one basal face), taken in cache-sized runs of beams that give the bits of one pass;
the mapped bounding box settles most misses before any vertex is mapped. Outgoing beams are
returned sorted by (incident direction, path code).

Layout, for numpy's sake: polygons are vertex-major (M, B) and the beams of a level are ordered
so that each vertex count is one contiguous group; directions are component-major (3, B) and
(beam, candidate) arrays candidate-major (4, B). Every operation then runs along a long
contiguous last axis: per-beam factors broadcast without numpy's buffered iteration, and
reductions over the few vertices are elementwise over rows.

A trace is a state (:class:`_Trace`) advanced level by level, so :func:`trace_blocks` can trace
several blocks of directions — a table bake's rows — each alone while its levels are large, and
the long tails of all of them together: light that total internal reflection keeps circulating
needs up to ≈ 300 levels of a few thousand beams per block, where numpy's fixed cost per level
would otherwise be paid once per block. Every bit is that of each block traced alone.

Bookkeeping per incident direction (fractions of the intercepted power)::

    sum(outgoing beam powers) + truncated + pruned = 1     (to rounding, ~1e-12)

``truncated`` is the internal power left when tracing stops (after ``max_internal`` internal
reflections, or — by default — once the untraced remainder is below ``remainder_tol`` = 0.1%,
DESIGN §1); ``pruned`` is the power of beams dropped because they carried less than
``prune_tol`` each.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .crystal import HexPrism
from .ice import check_refractive_index
from .optics import fresnel_reflectance, reflect
from .polygon import clip_columns, max_min_rows, pad_rows, polygon_area_2d

#: Default: trace until the untraced internal power is below this fraction (DESIGN §1).
DEFAULT_REMAINDER_TOL = 1e-3
#: Default: drop beams carrying less than this fraction of the intercepted power.
DEFAULT_PRUNE_TOL = 1e-6
#: Safety cap on internal reflections in the adaptive (default) mode. Light that total
#: internal reflection keeps circulating near the hexagon's periodic orbits leaves slowly: on
#: the 0.25° table grids (n = 1.31, prune 1e-5) the 0.1 % rule needs up to 268 (aspect 0.2),
#: 289 (1) and 275 (3) reflections, at 2° 206 (aspect 0.01) and 211 (100); 60, the former cap,
#: left up to 0.78 % untraced in 1218, 779 and 694 of the grids' 43 681 directions. 400 leaves
#: margin for other shapes and indices; where it binds, the remainder is ``truncated``.
#: Cost on those grids: +20–30 % bake CPU over a cap of 60 (2026-12-15, shared 2-core VM under
#: other agents' load 1–4, interleaved, medians: 22.0 → 24.1, 17.4 → 22.0 and 25.6 → 31.2
#: CPU-s for aspects 0.2, 1, 3), −25 % directions per CPU-second for the default rule.
ADAPTIVE_MAX_INTERNAL = 400
#: Faces whose |cos| with a travel direction is below this are treated as parallel to it.
GRAZING_COS = 1e-12
#: Beams per run in which a reflection level's hits are found: the run's temporaries (a few
#: MB) then stay in a core's cache. Measured on the project machine (process CPU, other load
#: alongside) for one 94 000-beam level: one run 0.112 s, runs of 6 000 beams 0.085 s; whole
#: table blocks are flat from 4 000 to 12 000.
HIT_CHUNK_BEAMS = 6000
#: Most straddling parts :func:`_hit_faces` clips in one batch, joined over its runs: a clip
#: pass costs ≈ 70 µs of numpy calls whatever its size, and a head level clips about one part
#: per beam. Measured on the project machine (shared, load 2-3) on the hit pairs of every tenth
#: level of a 0.25° aspect-3 bake, replayed: batches of 16 000 and 32 000 parts alike,
#: unbounded batches 25 % slower (out of cache); against clipping per run, the same process
#: alternating level by level, 0.97 of the time (separate processes showed 0.88-0.92, within
#: this machine's drift).
CLIP_BATCH = 16000
#: :func:`trace_blocks` sets a block's internal beams aside for the joint tail once fewer than
#: this many are left.
TAIL_BEAMS = 4000
#: ... and traces a pool to the end once this many blocks' tails have joined it: in a 0.25°
#: bake (19 blocks, about 10 a worker) each worker then pools all its tails. Measured on the
#: project machine, 0.25° aspect-3 2-worker bakes interleaved with a cap of 4 (medians of 2,
#: load 1.7-2.5 with other agents'): CPU 27.6 -> 25.3 s, worker peak RSS 421 -> 509 MB (the
#: finished blocks' rows go to files, so a pool holds only its own blocks' beams).
POOL_BLOCKS = 12


@dataclass(frozen=True)
class Beams:
    """Outgoing beams of many incident directions (flat arrays, one row per beam), sorted by
    ``(source, code)``.

    Attributes
    ----------
    source : ndarray of int, shape (B,)
        Index of the incident direction each beam belongs to.
    direction : ndarray, shape (B, 3)
        Unit travel direction of the outgoing light, crystal frame.
    power : ndarray, shape (B,)
        Fraction of the power intercepted by the crystal from that incident direction.
    path : ndarray of int8, shape (B, L), or None
        Faces in hit order, entry face first, padded with -1 (external reflection: ``[k]``).
    jacobian : ndarray, shape (B, 2, 3)
        Derivatives of ``direction`` w.r.t. the two incidence parameters (θ, φ by default).
    code : ndarray of int64, shape (B,)
        The face path as base-9 digits (face + 1): equal paths have equal codes.
    length : ndarray of int16, shape (B,)
        Faces on the path (1 = external reflection; internal reflections = length − 2).
    entry_face, exit_face : ndarray of int8, shape (B,)
        First and last face of the path.
    """

    source: np.ndarray
    direction: np.ndarray
    power: np.ndarray
    path: np.ndarray | None
    jacobian: np.ndarray
    code: np.ndarray
    length: np.ndarray
    entry_face: np.ndarray
    exit_face: np.ndarray

    def paths_as_lists(self):
        return [[int(f) for f in row if f >= 0] for row in self.path]


@dataclass(frozen=True)
class TraceResult:
    """Result of :func:`trace_beams` for N incident directions."""

    cross_section: np.ndarray  # (N,) projected area, crystal of diameter 1
    beams: Beams
    truncated: np.ndarray  # (N,)
    pruned: np.ndarray  # (N,)
    internal_reflections: int  # deepest level traced
    #: The distinct path codes, ascending, and each beam's index into them (B,): a by-product
    #: of sorting the beams, kept for the table bake (None where a result was built otherwise).
    path_codes: np.ndarray | None = None
    path_index: np.ndarray | None = None

    def energy_residual(self):
        """``1 − (beams + truncated + pruned)`` per incident direction, shape (N,)."""
        n = self.cross_section.shape[0]
        total = np.bincount(self.beams.source, weights=self.beams.power, minlength=n)
        return 1.0 - (total + self.truncated + self.pruned)


def check_directions(towards_light):
    """Validate incident directions: finite, non-zero; returns unit vectors (N, 3)."""
    s = np.atleast_2d(np.asarray(towards_light, dtype=float))
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"towards_light must have shape (N, 3), got {np.shape(towards_light)}")
    norm = np.linalg.norm(s, axis=1)
    if not np.all(np.isfinite(s)) or np.any(norm < 1e-12):
        raise ValueError("towards_light must be finite, non-zero direction vectors (got NaN, Inf or zero)")
    return s / norm[:, None]


def direction_from_angles(theta_rad, phi_rad):
    """Crystal-frame unit vectors from polar angle (from +Z) and azimuth (from +X to +Y)."""
    t = np.asarray(theta_rad, dtype=float)
    p = np.asarray(phi_rad, dtype=float)
    return np.stack(np.broadcast_arrays(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)), axis=-1)


@dataclass(frozen=True)
class _FaceFrames:
    """2-D coordinates on every face and the affine transfer maps between faces.

    Face f's points are ``x = origin[f] + to_world[f] @ (p, q)`` with ``(p, q) = to_face[f] @
    (x − origin[f])``. Prism faces: p along the face (horizontal), q = z; the face is the
    rectangle ``|p| <= half[f, 0]``, ``|q| <= half[f, 1]``. Basal faces: oblique coordinates
    p = x, q = x/2 + √3/2·y, so the hexagon is ``|p|, |q|, |q − p| <= apothem`` (``half[f]``;
    ``inf`` where a face has no such pair of edges). Every edge test is then a comparison of a
    coordinate range with a constant.

    Carrying a polygon from face i along travel direction t to face j's plane is the affine map
    ``u' = (K − w mᵀ) u + k + w s`` with ``w = to_face[j] @ t / (t·n_j)`` and the constants
    ``K = to_face[j] @ to_world[i]``, ``m = to_world[i]ᵀ n_j``, ``k = to_face[j] @ (o_i − o_j)``,
    ``s = n_j·(o_j − o_i)`` (stored per pair ``8 i + j``).
    """

    to_face: np.ndarray  # (8, 2, 3)
    half: np.ndarray  # (8, 3) half-widths of p, q, q − p
    area_scale: np.ndarray  # (8,) world area per unit (p, q) area
    polygons: tuple  # face polygons in face coordinates, (4 or 6, 2) each
    coef_t: np.ndarray  # (9, 64): K (2×2), m, k, s for the pair ``8 i + j``
    cand: np.ndarray  # (4, 96) candidate faces of the case ``(6 i + k)·2 + top``, see _candidate_case
    cand_const: np.ndarray  # (9, 4, 96): per case, the coef_t rows of its candidates
    cand_half: np.ndarray  # (3, 4, 1): the candidates' largest half-widths over the cases (for the cull)
    normals_t: np.ndarray  # (3, 8) face normals as columns
    normals: np.ndarray  # (8, 3) face normals as rows (the crystal's array)
    prism_axes: np.ndarray  # (2, 8): x, y components of every face's p axis (prism faces' is horizontal)
    basal_q: tuple  # x, y components of the basal faces' q axis (horizontal)


def _face_frames(crystal):
    normals = crystal.normals
    origin = normals * crystal.offsets[:, None]
    to_face = np.zeros((8, 2, 3))
    to_world = np.zeros((8, 3, 2))
    area_scale = np.ones(8)
    for f in range(8):
        n = normals[f]
        if f < 6:
            along = np.array([-n[1], n[0], 0.0])
            to_face[f] = [along, [0.0, 0.0, 1.0]]
            to_world[f] = np.stack([along, [0.0, 0.0, 1.0]], axis=1)
        else:
            to_face[f] = [[1.0, 0.0, 0.0], [0.5, 0.5 * math.sqrt(3.0), 0.0]]
            to_world[f] = [[1.0, 0.0], [-1.0 / math.sqrt(3.0), 2.0 / math.sqrt(3.0)], [0.0, 0.0]]
            area_scale[f] = 2.0 / math.sqrt(3.0)
    polygons = tuple(np.einsum("ck,vk->vc", to_face[f], crystal.face_vertices[f] - origin[f]) for f in range(8))
    half = np.full((8, 3), np.inf)
    for f, poly in enumerate(polygons):
        half[f, 0] = np.abs(poly[:, 0]).max()
        half[f, 1] = np.abs(poly[:, 1]).max()
        if f >= 6:
            half[f, 2] = np.abs(poly[:, 1] - poly[:, 0]).max()
    K = np.einsum("jck,ikd->ijcd", to_face, to_world)
    m = np.einsum("ikd,jk->ijd", to_world, normals)
    diff = origin[:, None, :] - origin[None, :, :]  # [i, j] = o_i − o_j
    k = np.einsum("jck,ijk->ijc", to_face, diff)
    s = -np.einsum("jk,ijk->ij", normals, diff)
    coef = np.concatenate([K.reshape(64, 4), m.reshape(64, 2), k.reshape(64, 2), s.reshape(64, 1)], axis=1)
    # _transfer_maps uses only the axes' non-zero components: check the zeros it relies on.
    assert np.all(to_face[:6, 0, 2] == 0.0) and np.all(to_face[:6, 1] == [0.0, 0.0, 1.0])
    assert np.all(to_face[6:, 0] == [1.0, 0.0, 0.0]) and np.all(to_face[6:, 1, 2] == 0.0)
    assert np.all(to_face[6, 1] == to_face[7, 1])
    coef_t = np.ascontiguousarray(coef.T)
    cases = np.arange(96)
    i, k, top = cases // 12, (cases // 2) % 6, cases % 2
    cand = np.stack([(k + 5) % 6, k, (k + 1) % 6, np.where(top == 1, 6, 7)])
    cand_const = coef_t[:, i[None, :] * 8 + cand]
    # All prism faces have one size and so do both basal faces (to rounding): the bounding-box
    # cull takes the largest half-width of each candidate row over the cases (conservative).
    cand_half = half[cand].max(axis=1).T[:, :, None].copy()
    return _FaceFrames(to_face=to_face, half=half, area_scale=area_scale, polygons=polygons,
                       coef_t=coef_t, cand=cand, cand_const=cand_const, cand_half=cand_half,
                       normals_t=np.ascontiguousarray(normals.T), normals=normals,
                       prism_axes=np.ascontiguousarray(to_face[:, 0, :2].T),
                       basal_q=tuple(float(v) for v in to_face[6, 1, :2]))


def _candidate_case(face, cos_t, lo=0):
    """Which faces a travel direction can reach, as a case index ``(6·face + k)·2 + top`` into
    ``_FaceFrames.cand`` (G,): the prism face k most nearly facing it and its two neighbours
    (the other three face away: at least 90° from it), and the basal face on its side (top =
    face 6). ``cos_t`` (8, N) is t·n per face of a batch whose columns ``lo`` to ``lo + G − 1``
    are these beams' (C-contiguous); faces k and k + 3 are antiparallel."""
    g = face.size
    rows = cos_t[:, lo:lo + g]
    a0, a1, a2 = np.abs(rows[0]), np.abs(rows[1]), np.abs(rows[2])
    # Arithmetic on the comparisons, not np.where: random conditions make numpy's selection
    # loops mispredict branches (several times the cost of a multiply).
    k = 2 - (a1 >= a2)
    k *= (a0 < a1) | (a0 < a2)
    at = k * cos_t.shape[1]
    at += np.arange(lo, lo + g)
    k += 3 * (cos_t.ravel().take(at) < 0.0)
    k += 6 * face
    k *= 2
    k += rows[6] > 0.0
    return k


def _transfer_maps(t, cand, const, case, cos_c, prism_axes, basal_q):
    """Affine maps ``u' = A u + b`` carrying each beam's face coordinates along its travel
    direction to the planes of its candidate faces.

    Parameters
    ----------
    t : ndarray, shape (3, G)
        The beams' travel directions (component-major).
    cand : ndarray of int, shape (4, G)
        Candidate target faces: rows 0-2 prism faces, row 3 a basal face (:func:`_candidate_case`).
    const : ndarray, shape (9, C, n_cases)
        The map constants of every case's candidates (``_FaceFrames.cand_const``).
    case : ndarray of int, shape (G,)
        Each beam's case (:func:`_candidate_case`); each constant row is gathered just before
        its use, so no (9, C, G) array goes through memory.
    cos_c : ndarray, shape (C, G)
        ``t·n_j`` of the candidates; only pairs with ``cos_c > GRAZING_COS`` are meaningful.
    prism_axes : ndarray, shape (2, 8)
        x and y components of each face's p axis (``_FaceFrames.prism_axes``).
    basal_q : tuple of float
        x and y components of the basal faces' q axis.

    Returns
    -------
    maps : ndarray, shape (6, C, G)
        ``A00, A01, A10, A11, b0, b1`` per pair.

    Notes
    -----
    ``w = to_face[j] @ t`` is formed from the axes' non-zero components only (a prism face's
    p axis is horizontal and its q axis is +Z; a basal face's p axis is +X and its q axis
    horizontal): for the four candidates of each beam, not all 16 face axes of every beam.
    """
    g = t.shape[1]
    inv = 1.0 / np.maximum(cos_c, GRAZING_COS)  # the same where meaningful, finite elsewhere
    w0 = np.empty((4, g))
    w1 = np.empty((4, g))
    side = cand[:3]
    np.multiply(prism_axes[0].take(side), t[0], out=w0[:3])
    w0[:3] += prism_axes[1].take(side) * t[1]
    w0[3] = t[0]
    w1[:3] = t[2]
    np.multiply(t[0], basal_q[0], out=w1[3])
    w1[3] += basal_q[1] * t[1]
    w0 *= inv
    w1 *= inv
    maps = np.empty((6,) + cos_c.shape)
    c = const[4].take(case, axis=1)
    np.multiply(w0, c, out=maps[0])
    np.multiply(w1, c, out=maps[2])
    c = const[5].take(case, axis=1)
    np.multiply(w0, c, out=maps[1])
    np.multiply(w1, c, out=maps[3])
    c = const[8].take(case, axis=1)
    np.multiply(w0, c, out=maps[4])
    np.multiply(w1, c, out=maps[5])
    for r in range(4):
        np.subtract(const[r].take(case, axis=1), maps[r], out=maps[r])
    maps[4] += const[6].take(case, axis=1)
    maps[5] += const[7].take(case, axis=1)
    return maps


#: The six edge tests of the face coordinates: (coordinate p, q or q − p, sign).
_EDGE_TESTS = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0))


@dataclass
class _Hits:
    """The (beam, face) pairs of one reflection level where an internal beam reaches a face.

    ``beam``, ``face``, ``cos``, ``area`` (K,): hit beam, face j, ``t·n_j`` and the world area
    of the part on face j (0 where clipping left less than a triangle). The parts' polygons,
    vertex-major in face j's coordinates: ``full`` lists ``(pair (k,), x (m, Q), y (m, Q),
    column (k,))`` for pairs whose whole beam lands on face j (columns of the mapped group
    arrays), ``part`` lists ``(pair (k,), x (M, k), y (M, k), count (k,))`` for the clipped ones
    (one entry per run of :func:`_hit_faces`, in pair order).
    """

    beam: np.ndarray
    face: np.ndarray
    cos: np.ndarray
    area: np.ndarray
    full: list
    part: tuple | None


def _affine(a, b, c, x, y):
    """``a·x + b·y + c`` (broadcast), built in place: one temporary, not three."""
    out = a * x
    out += b * y
    out += c
    return out


def _segment_columns(seg):
    """The columns of each segment's beams, in order, for :func:`_product` (a list of index
    arrays), or None when one segment holds them all."""
    if seg is None or seg.size == 0 or seg.min() == seg.max():
        return None
    order = np.argsort(seg, kind="stable")
    ends = np.flatnonzero(np.diff(seg.take(order))) + 1
    return np.split(order, ends)


def _product(a, t, cols):
    """``a @ t`` for component-major ``t`` (3, B); with ``cols`` (:func:`_segment_columns`)
    each segment's columns are multiplied on their own, as in a trace of that segment alone
    (BLAS may round a column differently with the product's shape: a lone column goes through
    its matrix-vector kernel, and very wide products tile their last columns differently)."""
    if cols is None:
        return a @ t
    out = np.empty((a.shape[0], t.shape[1]))
    for c in cols:
        out[:, c] = a @ t.take(c, axis=1)
    return out


def _hit_faces(frames, groups, face, t, aperp, cos_t, seg=None, cols=None):
    """Every (beam, face) pair where an internal beam reaches a face it travels towards.

    ``groups`` lists ``(start, x (m, G), y (m, G))``: the polygons of beams ``start`` to
    ``start + G − 1`` on their current faces ``face`` (B,), vertex-major, ``m`` vertices each.
    The image of each polygon's bounding box settles most misses without mapping any vertex;
    beams wholly inside a face keep their full cross-section without clipping; beams wholly
    outside an edge are dropped; only the rest are clipped, by the edges they cross.

    Every pair is settled on its own, so the beams go through in runs of at most
    ``HIT_CHUNK_BEAMS`` (:func:`_hit_chunk`), whose temporaries stay in the core's cache, and
    the runs' straddling parts are clipped in batches of up to ``CLIP_BATCH`` (:func:`_clip_parts`);
    the pairs, their order and their bits are those of one pass over all beams.

    ``seg`` (B,) and ``cols`` (:func:`_segment_columns`), given when the batch joins the beams
    of several traces (:func:`trace_blocks`), make every bit that of each trace alone: each
    clipped part's area is summed over as many slots as its own trace's widest clipped part
    of the level has (``cos_t``, a matrix product, the caller forms per trace).

    Returns
    -------
    _Hits
    """
    nb = face.size
    n_chunks = max(1, -(-nb // HIT_CHUNK_BEAMS))
    cuts = [nb * k // n_chunks for k in range(n_chunks + 1)]
    chunks = []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        if n_chunks == 1:
            chunks.append(_hit_chunk(frames, groups, face, aperp, cos_t, t))
            break
        sub = []
        for start, x, y in groups:
            g0, g1 = max(start, lo), min(start + x.shape[1], hi)
            if g1 > g0:
                sub.append((g0 - lo, x[:, g0 - start:g1 - start], y[:, g0 - start:g1 - start]))
        chunks.append(_hit_chunk(frames, sub, face[lo:hi], aperp[lo:hi], cos_t, t[:, lo:hi], lo))
    beam, hit_face, cos, area, full = [], [], [], [], []
    cut = []
    pair_at = 0
    for lo, (b, jk, ck, ar, pieces, straddling) in zip(cuts, chunks):
        if straddling is not None:
            cut.append((straddling[0] + pair_at,) + straddling[1:])
        full += [(q[0] + pair_at,) + q[1:] for q in pieces]
        beam.append(b + lo if lo else b)
        hit_face.append(jk)
        cos.append(ck)
        area.append(ar)
        pair_at += b.size
    if n_chunks == 1:
        beam, hit_face, cos, area = beam[0], hit_face[0], cos[0], area[0]
    else:
        beam, hit_face, cos, area = (np.concatenate(a) for a in (beam, hit_face, cos, area))
    # The runs' straddling parts are clipped together, in batches of at most CLIP_BATCH parts
    # (each part on its own: its bits do not depend on the batch).
    clipped = []
    while cut:
        n_take, n_parts = 0, 0
        while n_take < len(cut) and (n_take == 0 or n_parts + cut[n_take][0].size <= CLIP_BATCH):
            n_parts += cut[n_take][0].size
            n_take += 1
        batch, cut = cut[:n_take], cut[n_take:]
        clipped.append(_clip_parts(batch))
    # The clipped parts' areas: the shoelace sum runs over the slots of the widest clipped part
    # of the batch (a padding slot adds and subtracts one product, which can round), which is
    # the most slots any of them held while being clipped.
    width = max((c[1].shape[0] for c in clipped), default=0)
    seg_width = None
    if seg is not None:
        seg_width = np.zeros(int(seg.max()) + 1, dtype=np.int64)
        for c in clipped:
            np.maximum.at(seg_width, seg.take(beam.take(c[0])), c[4])
    part = []
    for pair, px, py, pc, _ in clipped:
        if seg_width is None:
            a2 = np.abs(polygon_area_2d(pad_rows(px, width), pad_rows(py, width)))
        else:
            a2 = np.empty(pair.size)
            w = seg_width.take(seg.take(beam.take(pair)))
            for wk in np.unique(w):
                sel = np.flatnonzero(w == wk)
                qx, qy = px[:wk].take(sel, axis=1), py[:wk].take(sel, axis=1)
                a2[sel] = np.abs(polygon_area_2d(pad_rows(qx, wk), pad_rows(qy, wk)))
        a2 *= frames.area_scale.take(hit_face.take(pair))
        a2 *= pc >= 3
        area[pair] = a2
        part.append((pair, px, py, pc))
    return _Hits(beam=beam, face=hit_face, cos=cos, area=area, full=full, part=part)


def _clip_parts(batch):
    """Clip straddling parts (:func:`_hit_chunk`'s, one entry per run: ``(pair, x, y, count,
    half (3, k), crosses (6, k))``, joined in order) by the face edges each crosses; returns
    ``(pair, x, y, count, held)``, ``held`` the most slots each part held while being clipped."""
    if len(batch) == 1:
        pair, px, py, pc, ph, pcross = batch[0]
    else:
        width = max(q[1].shape[0] for q in batch)
        pair = np.concatenate([q[0] for q in batch])
        px = np.concatenate([pad_rows(q[1], width) for q in batch], axis=1)
        py = np.concatenate([pad_rows(q[2], width) for q in batch], axis=1)
        pc = np.concatenate([q[3] for q in batch])
        ph = np.concatenate([q[4] for q in batch], axis=1)
        pcross = np.concatenate([q[5] for q in batch], axis=1)
    held = pc.copy()
    # Each part is clipped by the edges it crosses in the order of _EDGE_TESTS: per coordinate
    # (p, q, q − p) one pass clips every part by the first of its two edges it crosses (the +
    # edge, else the − one), a second the few that cross both by the − edge.
    for coord in range(3):
        plus, minus = pcross[2 * coord], pcross[2 * coord + 1]
        for second in (False, True):
            sel = np.nonzero((plus & minus if second else plus | minus) & (pc > 0))[0]
            if sel.size == 0:
                continue
            f = (px if coord == 0 else py).take(sel, axis=1)
            if coord == 2:
                f -= px.take(sel, axis=1)
            h = ph[coord].take(sel)
            if second:
                np.subtract(-h, f, out=f)  # (−h) − f: the bits of (−f) − h
            else:
                f *= np.where(plus.take(sel), 1.0, -1.0)  # × ±1: exact
                f -= h
            px, py = clip_columns(px, py, pc, sel, f)
            np.maximum(held, pc, out=held)
    return pair, px, py, pc, held


def _hit_chunk(frames, groups, face, aperp, cos_t, t, lo=0):
    """The pairs of one run of beams for :func:`_hit_faces` (``t`` (3, B): their travel
    directions; ``cos_t`` (8, N) the whole batch's t·n, these beams from column ``lo``),
    returned as ``(beam, face, cos, area, full, part)`` in :class:`_Hits`' terms, except that
    ``part`` holds the straddling pairs not yet clipped, ``(pair, x, y, count, half (3, k),
    crosses (6, k))`` (:func:`_clip_parts`), and their ``area`` is not yet filled in."""
    nb = face.size
    # Dense over (candidate face, beam) first: cheap elementwise work settles most pairs. All
    # per-pair arrays are candidate-major (C, B): numpy broadcasts a per-beam (B,) array over
    # them without buffering, which a short last axis would force.
    case = _candidate_case(face, cos_t, lo)
    cand = frames.cand.take(case, axis=1)  # (4, B)
    at = cand * cos_t.shape[1]
    at += np.arange(lo, lo + nb)
    cg = cos_t.ravel().take(at)
    maps = _transfer_maps(t, cand, frames.cand_const, case, cg, frames.prism_axes, frames.basal_q)
    a00, a01, a10, a11, b0, b1 = maps
    # Bounding boxes of the polygons on their own faces, mapped: a conservative range.
    cx, cy, ex, ey = np.empty((4, nb))
    for start, x, y in groups:
        sl = slice(start, start + x.shape[1])
        hi, lo = max_min_rows(x)
        cx[sl] = 0.5 * (hi + lo)
        ex[sl] = 0.5 * (hi - lo)
        hi, lo = max_min_rows(y)
        cy[sl] = 0.5 * (hi + lo)
        ey[sl] = 0.5 * (hi - lo)
    hp, hq, hr = frames.cand_half  # (4, 1) each; hr = inf for the prism candidates
    mc0 = _affine(a00, a01, b0, cx, cy)
    mc1 = _affine(a10, a11, b1, cx, cy)
    near = cg > GRAZING_COS
    near &= np.abs(mc0) - (np.abs(a00) * ex + np.abs(a01) * ey) <= hp
    near &= np.abs(mc1) - (np.abs(a10) * ex + np.abs(a11) * ey) <= hq
    # q − p bounds only the basal candidate (row 3): prism faces have no such edges.
    near[3] &= np.abs(mc1[3] - mc0[3]) - (np.abs(a10[3] - a00[3]) * ex + np.abs(a11[3] - a01[3]) * ey) <= hr[3]
    flat = np.flatnonzero(near.T)  # beam-major: the pairs of each group are contiguous
    r = flat >> 2
    col = flat & 3
    flat = col * nb + r
    j = cand.ravel().take(flat)
    c = cg.ravel().take(flat)
    pm = maps.reshape(6, -1).take(flat, axis=1)
    n_near = r.size
    ext = np.empty((6, n_near))  # max, min of p, q and q − p over the mapped vertices
    # The mapped vertices of all near pairs in one vertex-major batch (slots past a polygon's
    # count unset): the clipped pairs are then one gather from it.
    bounds = np.searchsorted(r, [g[0] for g in groups] + [nb])
    live = [gi for gi in range(len(groups)) if bounds[gi] < bounds[gi + 1]]
    width_all = max((groups[gi][1].shape[0] for gi in live), default=1)
    big_u = np.empty((width_all, n_near))
    big_v = np.empty((width_all, n_near))
    n_vert = np.empty(n_near, dtype=np.int64)
    mapped = []
    for gi in live:
        start, x, y = groups[gi]
        lo_pair, hi_pair = bounds[gi], bounds[gi + 1]
        m = x.shape[0]
        sl = slice(lo_pair, hi_pair)
        rows = r[sl] - start
        gx = x.take(rows, axis=1)
        gy = y.take(rows, axis=1)
        m0, m1, m2, m3, m4, m5 = pm[:, sl]
        u = big_u[:m, sl]
        np.multiply(m0, gx, out=u)
        u += m1 * gy
        u += m4
        v = big_v[:m, sl]
        np.multiply(m2, gx, out=v)
        v += m3 * gy
        v += m5
        n_vert[sl] = m
        w = v - u
        ext[0, sl], ext[1, sl] = max_min_rows(u)
        ext[2, sl], ext[3, sl] = max_min_rows(v)
        ext[4, sl], ext[5, sl] = max_min_rows(w)
        mapped.append((lo_pair, u, v))
    half = frames.half.T.take(j, axis=1)  # (3, Q)
    crosses = np.empty((6, n_near), dtype=bool)
    miss = np.zeros(n_near, dtype=bool)
    for e in range(3):
        h = half[e]
        np.greater(ext[2 * e], h, out=crosses[2 * e])
        np.less(ext[2 * e + 1], -h, out=crosses[2 * e + 1])
        miss |= ext[2 * e + 1] > h
        miss |= ext[2 * e] < -h
    partial = crosses.any(axis=0)
    hit = ~miss
    keep = np.nonzero(hit)[0]
    renumber = np.empty(n_near, dtype=np.intp)  # a kept pair's position among the kept ones
    renumber[keep] = np.arange(keep.size)
    b = r.take(keep)
    jk = j.take(keep)
    ck = c.take(keep)
    pk = partial.take(keep)
    area = aperp.take(b) / ck
    area *= ~pk
    full_pieces = []
    whole = hit & ~partial
    for lo_pair, u, v in mapped:
        hi_pair = lo_pair + u.shape[1]
        cols = np.nonzero(whole[lo_pair:hi_pair])[0]
        if cols.size:
            full_pieces.append((renumber[lo_pair + cols], u, v, cols))
    part = None
    near_idx = np.nonzero(hit & partial)[0]
    if near_idx.size:
        pc = n_vert.take(near_idx)
        width = int(pc.max())
        px = big_u[:width].take(near_idx, axis=1)
        py = big_v[:width].take(near_idx, axis=1)
        for k in range(int(pc.min()), width):
            pad = pc <= k  # padding slots repeat vertex 0
            np.copyto(px[k], px[0], where=pad)
            np.copyto(py[k], py[0], where=pad)
        part = (renumber.take(near_idx), px, py, pc, half.take(near_idx, axis=1), crosses.take(near_idx, axis=1))
    return b, jk, ck, area, full_pieces, part


def _internal_reflectance(cos_i, n):
    """Unpolarised Fresnel reflectance inside ice of index ``n`` at incidence cosines ``cos_i``
    in (0, 1]: :func:`~halo_addon.core.optics.fresnel_reflectance` with ``n_ratio = 1/n``
    term by term, without its input checks (1 at total internal reflection)."""
    m = 1.0 / n
    ct2 = 1.0 - (1.0 - cos_i * cos_i) / (m * m)
    ct = np.sqrt(np.maximum(ct2, 0.0))
    mct = m * ct
    rs = (cos_i - mct) / (cos_i + mct)
    mci = m * cos_i
    rp = (mci - ct) / (mci + ct)
    r = rs * rs
    r += rp * rp
    r *= 0.5
    # At total internal reflection ct = 0, so rs = rp = 1 exactly and r = 1: no mask needed.
    return r


def _dot3(a, b):
    """Sum over the leading 3-vector axis of component-major arrays: ``a (3, …)·b (3, …)``."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def _minus_outer(dd, a, v, out=None):
    """``dd − a[:, None, :] · v`` for ``dd`` (2, 3, B), ``a`` (2, B), ``v`` (3, B), row by row
    (the same operations, without a (2, 3, B) temporary); ``out`` may be ``dd``."""
    out = np.empty_like(dd) if out is None else out
    tmp = np.empty(dd.shape[2:])
    for q in range(dd.shape[0]):
        for k in range(3):
            np.multiply(a[q], v[k], out=tmp)
            np.subtract(dd[q, k], tmp, out=out[q, k])
    return out


def _refract_jac(d, dd, normal, n_ratio):
    """Refract travel directions ``d`` (3, B) and their derivatives ``dd`` (2, 3, B) at
    interfaces with unit normals ``normal`` (3, B) (component-major); returns the refracted
    directions (3, B), their derivatives (2, 3, B) and the total-internal-reflection flags (B,)."""
    c = _dot3(d, normal)
    flip = c < 0.0
    # Beams leaving the crystal travel towards their face's outward normal: no flip (the
    # factor below is then exactly 1).
    nrm = normal * (1.0 - 2.0 * flip) if flip.any() else normal
    c = np.abs(c)
    tang = d - c * nrm
    dc = dd[:, 0] * nrm[0]
    dc += dd[:, 1] * nrm[1]
    dc += dd[:, 2] * nrm[2]
    dtang = _minus_outer(dd, dc, nrm)
    m = n_ratio
    sin2 = _dot3(tang, tang) / (m * m)
    tir = sin2 >= 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin2, 0.0, 1.0))
    out = tang / m + cos_t * nrm
    dcos = dtang[:, 0] * tang[0]
    dcos += dtang[:, 1] * tang[1]
    dcos += dtang[:, 2] * tang[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        dcos /= -(m * m) * cos_t
    dcos = np.where(np.isfinite(dcos), dcos, 0.0)
    # The derivatives dtang / m + dcos nrm, formed row by row in dtang's memory (no (2, 3, B)
    # temporaries).
    tmp = np.empty(dcos.shape[1:])
    for q in range(dtang.shape[0]):
        for k in range(3):
            row = dtang[q, k]
            np.divide(row, m, out=row)
            np.multiply(dcos[q], nrm[k], out=tmp)
            row += tmp
    return out, dtang, tir


def _reflect_jac(d, dd, normal):
    dn = np.einsum("bqk,bk->bq", dd, normal)
    return reflect(d, normal), dd - 2.0 * dn[:, :, None] * normal[:, None, :]


def angle_tangents(towards_light):
    """Derivatives of unit vectors w.r.t. (polar angle θ, azimuth φ), shape (N, 2, 3).

    At the pole (sin θ = 0) the φ tangent is zero.
    """
    s = np.asarray(towards_light, dtype=float)
    rho = np.hypot(s[:, 0], s[:, 1])
    safe = np.where(rho > 0.0, rho, 1.0)
    cphi = np.where(rho > 0.0, s[:, 0] / safe, 1.0)
    sphi = np.where(rho > 0.0, s[:, 1] / safe, 0.0)
    d_theta = np.stack([s[:, 2] * cphi, s[:, 2] * sphi, -rho], axis=1)
    d_phi = np.stack([-s[:, 1], s[:, 0], np.zeros_like(rho)], axis=1)
    return np.stack([d_theta, d_phi], axis=1)


#: Path codes: base-9 digits (face + 1), reduced modulo this Mersenne prime (exact below 20 faces).
PATH_CODE_MODULUS = (1 << 61) - 1


def _append_face(code, face):
    """``(9·code + face + 1) mod (2⁶¹ − 1)`` without overflowing 64 bits.

    ``8·code mod M`` is a 3-bit rotation within 61 bits for the Mersenne prime M.
    """
    c = code.astype(np.uint64)
    m = np.uint64(PATH_CODE_MODULUS)
    eight = ((c << np.uint64(3)) & m) | (c >> np.uint64(58))
    y = eight + c + (np.asarray(face).astype(np.uint64) + np.uint64(1))  # < 3M < 2⁶³
    y -= m * (y >= m)
    y -= m * (y >= m)
    return y.astype(np.int64)


def _check_trace_args(crystal, refractive_index, max_internal, remainder_tol, prune_tol):
    if not isinstance(crystal, HexPrism):
        crystal = HexPrism(crystal)
    n = check_refractive_index(refractive_index)
    for name, value in (("remainder_tol", remainder_tol), ("prune_tol", prune_tol)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value < 1.0):
            raise ValueError(f"{name} must be a number in [0, 1), got {value!r}")
    if max_internal is not None:
        ok = isinstance(max_internal, (int, float, np.integer, np.floating)) and not isinstance(max_internal, bool)
        if not ok or not math.isfinite(max_internal) or int(max_internal) != max_internal or max_internal < 0:
            raise ValueError(f"max_internal must be a non-negative integer, got {max_internal!r}")
        max_internal = int(max_internal)
    return crystal, n, max_internal


def trace_beams(crystal, refractive_index, towards_light, max_internal=None,
                remainder_tol=DEFAULT_REMAINDER_TOL, prune_tol=DEFAULT_PRUNE_TOL,
                keep_paths=True, tangents=None):
    """Trace every outgoing beam for many incident directions.

    Parameters
    ----------
    crystal : HexPrism or float
        The crystal, or its aspect ratio.
    refractive_index : float
        Real index of ice (> 1).
    towards_light : array_like, shape (N, 3)
        Directions towards the light source, crystal frame (normalised here).
    max_internal : int or None
        Trace up to this many internal reflections; None = until the untraced remainder of
        each direction is below ``remainder_tol`` (capped at ``ADAPTIVE_MAX_INTERNAL``).
    remainder_tol : float
        Adaptive stopping threshold (fraction of intercepted power).
    prune_tol : float
        Beams (inside or outgoing) carrying less than this are dropped into ``pruned``.
    keep_paths : bool
        Build the full face-path array (``Beams.path``); codes are always built.
    tangents : array_like, shape (N, 2, 3), optional
        Derivatives of ``towards_light`` w.r.t. two parameters; the beams' direction
        Jacobians are taken w.r.t. them. Default: w.r.t. (θ, φ), see :func:`angle_tangents`.

    Returns
    -------
    TraceResult
    """
    crystal, n, max_internal = _check_trace_args(crystal, refractive_index, max_internal, remainder_tol, prune_tol)
    s = check_directions(towards_light)
    frames = _face_frames(crystal)
    rule = _Rule(n, max_internal, remainder_tol, prune_tol, ADAPTIVE_MAX_INTERNAL)
    trace = _start_trace(crystal, frames, n, s, tangents, keep_paths)
    _advance(trace, frames, rule)
    return _finish_trace(trace)


def trace_blocks(crystal, refractive_index, blocks, max_internal=None, remainder_tol=DEFAULT_REMAINDER_TOL,
                 prune_tol=DEFAULT_PRUNE_TOL, tail_beams=None, finish=None, exit_dtype=np.float64):
    """:func:`trace_beams` of several blocks of incident directions, their deep levels traced
    together; the results are bit for bit those of one :func:`trace_beams` call per block.

    Each block is traced alone while it has at least ``tail_beams`` internal beams, and its
    remaining internal beams — the long tail of light that total internal reflection keeps
    inside — join a pool of the earlier blocks' tails. The pool is traced on, a level in one
    batch, whenever it holds at least ``tail_beams``, and to the end after the last block: a
    level's fixed cost in numpy calls (≈ 0.6 ms) is paid once for many blocks' tails, and
    every batch stays about as small as a block's level that fills the cache (a pool of many
    whole tails would not: per beam a 16 000-beam level costs more than a 4 000-beam one).

    Parameters
    ----------
    crystal, refractive_index, max_internal, remainder_tol, prune_tol
        As :func:`trace_beams` (paths are not kept: ``keep_paths=False``).
    blocks : iterable of (towards_light (N_k, 3), tangents (N_k, 2, 3) or None)
        The blocks, read one at a time as the previous one's head is done (a generator may
        hand out work as it goes).
    tail_beams : int, optional
        A block's internal beams join the pool once fewer than this are left (default
        :data:`TAIL_BEAMS`).
    finish : callable, optional
        ``finish(k, result)`` is called on block k's TraceResult as soon as it is complete and
        its return value kept instead (a bake turns the result into its compact table rows,
        so the blocks' float64 beams need not all be held at once).
    exit_dtype : numpy dtype, optional
        Dtype of the beams' ``direction`` and ``jacobian`` (float64 by default). A bake stores
        float32: converted as each level's beams leave the crystal (the values of converting
        the finished float64 arrays; half the bytes to hold, join and sort).

    Returns
    -------
    list
        One TraceResult (or ``finish``'s value) per block, in the order read.
    """
    crystal, n, max_internal = _check_trace_args(crystal, refractive_index, max_internal, remainder_tol, prune_tol)
    tail_beams = TAIL_BEAMS if tail_beams is None else int(tail_beams)
    frames = _face_frames(crystal)
    rule = _Rule(n, max_internal, remainder_tol, prune_tol, ADAPTIVE_MAX_INTERNAL)
    finish = (lambda k, result: result) if finish is None else finish
    results, tails, pool = [], [], None

    def drain():
        _advance(pool, frames, rule)
        _hand_back(pool, [tr for _, tr in tails])
        for k, tr in tails:
            results[k] = finish(k, _finish_trace(tr))
        tails.clear()

    for k, (towards_light, tangents) in enumerate(blocks):
        trace = _start_trace(crystal, frames, n, check_directions(towards_light), tangents, False, exit_dtype)
        _advance(trace, frames, rule, min_beams=tail_beams)
        results.append(None)
        if not trace.src.size:
            results[k] = finish(k, _finish_trace(trace))
            continue
        tails.append((k, trace))
        pool = _merge_traces(pool, trace)
        _advance(pool, frames, rule, min_beams=tail_beams)
        if len(tails) == POOL_BLOCKS:
            # A pool of many blocks would hold all their outgoing beams meanwhile (fresh
            # memory is slow to touch on the project machine): trace this one to the end.
            drain()
            pool = None
    if tails:
        drain()
    return results


@dataclass(frozen=True)
class _Rule:
    """When tracing stops, and what is pruned (:func:`trace_beams`' arguments)."""

    n: float
    max_internal: int | None
    remainder_tol: float
    prune_tol: float
    adaptive_cap: int


@dataclass
class _Trace:
    """A trace in progress: the outgoing beams so far (per level, in ``out``), the per-direction
    bookkeeping, and the internal beams of the next level, grouped by vertex count (``groups``
    as in :func:`_hit_faces`), with per-beam arrays in that order.

    ``seg`` (N,) is set on a trace that joins several (:func:`_merge_traces`): the trace each
    direction came from. ``levels`` (N,): levels traced per direction (1 + the deepest level
    at which it had internal beams).
    """

    n_dir: int
    cross: np.ndarray
    truncated: np.ndarray
    pruned: np.ndarray
    levels: np.ndarray
    out: dict
    out_path: list | None
    src: np.ndarray
    face: np.ndarray
    power: np.ndarray
    aperp: np.ndarray
    code: np.ndarray
    entry: np.ndarray
    level: np.ndarray  # (B,) internal reflections undergone by each internal beam
    t: np.ndarray  # (3, B) travel directions
    dt: np.ndarray  # (2, 3, B) their derivatives
    groups: list
    path: np.ndarray | None
    seg: np.ndarray | None = None
    exit_dtype: type = np.float64  # of the outgoing beams' direction and jacobian


_OUT_KEYS = ("source", "direction", "jacobian", "power", "code", "length", "entry", "exit")


def _start_trace(crystal, frames, n, s, tangents, keep_paths, exit_dtype=np.float64):
    """Set up a trace of unit directions ``s`` (N, 3): external reflections, and the beams
    refracted in at every lit face (level 0); outgoing directions and their derivatives are
    kept as ``exit_dtype`` (internal ones stay float64)."""
    n_dir = s.shape[0]
    tan = angle_tangents(s) if tangents is None else np.asarray(tangents, dtype=float).reshape(n_dir, 2, 3)
    normals = crystal.normals

    cos_in = s @ normals.T  # (N, 8)
    proj = crystal.face_areas * np.maximum(cos_in, 0.0)
    cross = proj.sum(axis=1)
    src, face = np.nonzero(cos_in > GRAZING_COS)
    frac = proj[src, face] / cross[src]
    ci = cos_in[src, face]
    r_ext = fresnel_reflectance(ci, n)
    incoming = -s[src]
    d_incoming = -tan[src]
    nf = normals[face]

    ext_dir, ext_jac = _reflect_jac(incoming, d_incoming, nf)
    code = (face + 1).astype(np.int64)
    out = {"source": [src], "direction": [ext_dir], "jacobian": [ext_jac], "power": [frac * r_ext],
           "code": [code], "length": [np.ones(src.size, dtype=np.int16)], "entry": [face.astype(np.int8)],
           "exit": [face.astype(np.int8)]}
    out_path = [face[:, None].astype(np.int8)] if keep_paths else None

    # Internal beams: polygon on the entry face, refracted travel direction; beams ordered by
    # the vertex count of their polygon so that each count is one contiguous group.
    # Directions inside are component-major: t (3, B), dt (2, 3, B).
    t, dt, _ = _refract_jac(np.ascontiguousarray(incoming.T), np.ascontiguousarray(d_incoming.transpose(1, 2, 0)),
                            np.ascontiguousarray(nf.T), n)
    power = frac * (1.0 - r_ext)
    aperp = crystal.face_areas[face] * np.abs(_dot3(t, nf.T))
    sizes = np.array([len(p) for p in frames.polygons])
    order = np.argsort(sizes[face], kind="stable")
    src, face, power, aperp, code = src[order], face[order], power[order], aperp[order], code[order]
    t, dt = t.take(order, axis=1), dt.take(order, axis=2)
    groups = []  # (first beam, x (m, G), y (m, G)) in the coordinates of the beams' faces
    start = 0
    for m in np.unique(sizes[face]):
        by_face = np.zeros((8, m, 2))
        for f in np.nonzero(sizes == m)[0]:
            by_face[f] = frames.polygons[f]
        g = face[start:start + np.count_nonzero(sizes[face] == m)]
        groups.append((start, np.ascontiguousarray(by_face[g, :, 0].T), np.ascontiguousarray(by_face[g, :, 1].T)))
        start += g.size
    return _Trace(n_dir=n_dir, cross=cross, truncated=np.zeros(n_dir), pruned=np.zeros(n_dir),
                  levels=np.zeros(n_dir, dtype=np.int64), out=out, out_path=out_path, src=src, face=face,
                  power=power, aperp=aperp, code=code, entry=face.astype(np.int8),
                  level=np.zeros(src.size, dtype=np.int16), t=t, dt=dt, groups=groups,
                  path=face[:, None].astype(np.int8) if keep_paths else None, exit_dtype=exit_dtype)


def _advance(tr, frames, rule, min_beams=0):
    """Trace ``tr`` level by level while it has internal beams, and at least ``min_beams``."""
    n = rule.n
    prune_tol = rule.prune_tol
    normals_t = frames.normals_t
    n_dir = tr.n_dir
    truncated, pruned, out, out_path = tr.truncated, tr.pruned, tr.out, tr.out_path
    keep_paths = out_path is not None
    # Outgoing beams kept narrower (a bake's float32) are converted as they are made: the
    # values are those of converting at the end, and the trace holds fewer bytes meanwhile.
    narrow = None if np.dtype(tr.exit_dtype) == np.float64 else tr.exit_dtype
    src, face, power, aperp, code, entry, level = tr.src, tr.face, tr.power, tr.aperp, tr.code, tr.entry, tr.level
    t, dt, groups, path = tr.t, tr.dt, tr.groups, tr.path
    while src.size and src.size >= min_beams:
        tr.levels[src] = level + 1
        seg = None if tr.seg is None else tr.seg.take(src)
        seg_cols = _segment_columns(seg)
        # Pair each internal beam with every face it travels towards (all faces in one batch).
        cos_t = _product(frames.normals, t, seg_cols)  # (8, B)
        hits = _hit_faces(frames, groups, face, t, aperp, cos_t, seg=None if seg_cols is None else seg,
                          cols=seg_cols)
        b, j, cj, area = hits.beam, hits.face, hits.cos, hits.area
        sub_power = power.take(b) * (area * cj / aperp.take(b))
        bsrc = src.take(b)
        # Numerical leaks of the tiling (|sum of hit fractions − 1| ~ 1e-15) go to `pruned`.
        lost = power - np.bincount(b, weights=sub_power, minlength=power.size)
        pruned += np.bincount(src, weights=lost, minlength=n_dir)
        r_int = _internal_reflectance(cj, n)  # 1 at total internal reflection
        new_code = _append_face(code.take(b), j)
        new_path = np.concatenate([path[b], j[:, None].astype(np.int8)], axis=1) if keep_paths else None
        exit_pow = sub_power * (1.0 - r_int)
        ok = exit_pow > 0.0
        big = ok & (exit_pow >= prune_tol)
        small = ok & ~big
        sel = np.nonzero(big)[0]
        # Refract only the beams that are kept.
        bs = b.take(sel)
        exit_dir, exit_jac, tir = _refract_jac(t.take(bs, axis=1), dt.take(bs, axis=2),
                                               normals_t.take(j.take(sel), axis=1), 1.0 / n)
        if tir.any():
            # Rounding at the critical angle (R < 1 in Fresnel, sin > 1 in Snell): the sliver
            # of power goes to `pruned`.
            small[sel[tir]] = True
            sel = sel[~tir]
            bs, exit_dir, exit_jac = bs[~tir], exit_dir[:, ~tir], exit_jac[:, :, ~tir]
        if small.any():
            pruned += np.bincount(bsrc.compress(small), weights=exit_pow.compress(small), minlength=n_dir)
        out["source"].append(bsrc.take(sel))
        out["direction"].append(exit_dir if narrow is None else exit_dir.astype(narrow))
        out["jacobian"].append(exit_jac if narrow is None else exit_jac.astype(narrow))
        out["power"].append(exit_pow.take(sel))
        out["code"].append(new_code.take(sel))
        out["length"].append(level.take(bs) + np.int16(2))
        out["entry"].append(entry.take(bs))
        out["exit"].append(j.take(sel).astype(np.int8))
        if keep_paths:
            out_path.append(new_path[sel])

        # Reflected beams continue inside.
        new_level = level.take(b) + np.int16(1)
        ref_pow = sub_power * r_int
        if rule.max_internal is not None:
            stop = new_level > rule.max_internal
        else:
            remaining = np.bincount(bsrc, weights=ref_pow, minlength=n_dir)
            stop = (remaining < rule.remainder_tol).take(bsrc)
            stop |= new_level > rule.adaptive_cap
        if stop.any():
            truncated += np.bincount(bsrc.compress(stop), weights=ref_pow.compress(stop), minlength=n_dir)
        small = ~stop & (ref_pow < prune_tol)
        if small.any():
            pruned += np.bincount(bsrc.compress(small), weights=ref_pow.compress(small), minlength=n_dir)
        go = ~stop & ~small & (area > 0.0)
        # The continuing beams' polygons, grouped by vertex count (one contiguous run each).
        # (np.compress, not boolean indexing: the same elements, without its slower loop.)
        by_count = {}
        for pair, x, y, cols in hits.full:
            sel = go.take(pair)
            if sel.any():
                c_sel = cols.compress(sel)
                by_count.setdefault(x.shape[0], []).append((pair.compress(sel), x.take(c_sel, axis=1),
                                                            y.take(c_sel, axis=1)))
        for pair, x, y, pc in hits.part:
            sel = go.take(pair)
            pc = (pc * sel).astype(np.int8)
            # The continuing parts by vertex count, each count's columns in pair order.
            by_pc = np.argsort(pc, kind="stable")
            ends = np.cumsum(np.bincount(pc))
            for cnt in range(3, ends.size):
                cols = by_pc[ends[cnt - 1]:ends[cnt]]
                if cols.size:
                    by_count.setdefault(cnt, []).append((pair.take(cols), x[:cnt].take(cols, axis=1),
                                                         y[:cnt].take(cols, axis=1)))
        groups, order = _join_groups(by_count)
        src = bsrc.take(order)
        bo = b.take(order)
        # Reflection in face j: t' = t − 2 (t·n_j) n_j, and t·n_j is the hit's cosine.
        nj = normals_t.take(j.take(order), axis=1)
        dt = dt.take(bo, axis=2)
        dn = dt[:, 0] * nj[0]
        dn += dt[:, 1] * nj[1]
        dn += dt[:, 2] * nj[2]
        dn *= 2.0
        _minus_outer(dt, dn, nj, out=dt)
        t = t.take(bo, axis=1)
        t -= (2.0 * cj.take(order)) * nj
        power = ref_pow.take(order)
        face = j.take(order)
        aperp = area.take(order) * cj.take(order)
        code = new_code.take(order)
        entry = entry.take(bo)
        level = new_level.take(order)
        if keep_paths:
            path = new_path[order]
    tr.src, tr.face, tr.power, tr.aperp, tr.code, tr.entry, tr.level = src, face, power, aperp, code, entry, level
    tr.t, tr.dt, tr.groups, tr.path = t, dt, groups, path


def _join_groups(by_count):
    """Groups ``(start, x, y)`` of consecutive beams by vertex count from ``by_count`` (count →
    list of ``(beam indices, x (count, k), y (count, k))``), and the beams' order (indices)."""
    groups = []
    order = []
    start = 0
    for cnt in sorted(by_count):
        lst = by_count[cnt]
        order += [q[0] for q in lst]
        x = np.concatenate([q[1] for q in lst], axis=1) if len(lst) > 1 else lst[0][1]
        y = np.concatenate([q[2] for q in lst], axis=1) if len(lst) > 1 else lst[0][2]
        groups.append((start, x, y))
        start += x.shape[1]
    order = np.concatenate(order) if order else np.zeros(0, dtype=np.int64)
    return groups, order


def _merge_traces(pool, trace):
    """A pool of traces (paths not kept) with ``trace``'s directions and internal beams added
    after the pool's (``pool`` None: a pool of ``trace`` alone). The pool's outgoing beams so
    far stay; ``seg`` says which trace each direction came from. Within every vertex count the
    pool's beams come first, then the trace's, each in their own order: so the per-direction
    sums of later levels add the same terms in the same order as each trace alone."""
    if trace.out_path is not None:
        raise ValueError("traces can be pooled only without paths")
    if pool is None:
        pool = _Trace(n_dir=0, cross=trace.cross[:0], truncated=trace.truncated[:0], pruned=trace.pruned[:0],
                      levels=trace.levels[:0], out={k: [] for k in _OUT_KEYS}, out_path=None, src=trace.src[:0],
                      face=trace.face[:0], power=trace.power[:0], aperp=trace.aperp[:0], code=trace.code[:0],
                      entry=trace.entry[:0], level=trace.level[:0], t=trace.t[:, :0], dt=trace.dt[:, :, :0],
                      groups=[], path=None, seg=np.zeros(0, dtype=np.int64), exit_dtype=trace.exit_dtype)
    members = [pool, trace]
    beam_at = (0, pool.src.size)
    by_count = {}
    for k, tr in enumerate(members):
        for start, x, y in tr.groups:
            by_count.setdefault(x.shape[0], []).append((beam_at[k] + np.arange(start, start + x.shape[1]), x, y))
    groups, order = _join_groups(by_count)

    def cat(name):
        return np.concatenate([getattr(tr, name) for tr in members], axis=-1).take(order, axis=-1)

    def per_dir(name):
        return np.concatenate([getattr(pool, name), getattr(trace, name)])

    n_members = int(pool.seg.max(initial=-1)) + 1
    pool.src = np.concatenate([pool.src, trace.src + pool.n_dir]).take(order)
    for name in ("face", "power", "aperp", "code", "entry", "level", "t", "dt"):
        setattr(pool, name, cat(name))
    for name in ("cross", "truncated", "pruned", "levels"):
        setattr(pool, name, per_dir(name))
    pool.seg = np.concatenate([pool.seg, np.full(trace.n_dir, n_members)])
    pool.n_dir += trace.n_dir
    pool.groups = groups
    return pool


def _hand_back(merged, traces):
    """Give each trace merged by :func:`_merge_traces` its outgoing beams (level by level) and
    bookkeeping from ``merged``, traced to the end."""
    dir_at = np.concatenate([[0], np.cumsum([tr.n_dir for tr in traces])])
    for step in range(len(merged.out["source"])):
        seg = merged.seg.take(merged.out["source"][step])
        by_seg = np.argsort(seg, kind="stable")
        ends = np.searchsorted(seg.take(by_seg), np.arange(len(traces) + 1))
        for k, tr in enumerate(traces):
            idx = by_seg[ends[k]:ends[k + 1]]
            for key in _OUT_KEYS:
                tr.out[key].append(merged.out[key][step].take(idx, axis=-1))
            tr.out["source"][-1] -= dir_at[k]
    for k, tr in enumerate(traces):
        sl = slice(dir_at[k], dir_at[k + 1])
        tr.truncated, tr.pruned, tr.levels = merged.truncated[sl], merged.pruned[sl], merged.levels[sl]
        tr.src = merged.src[:0]


def _finish_trace(tr):
    """The :class:`TraceResult` of a trace traced to the end."""
    out, out_path = tr.out, tr.out_path
    dirs, jacs = out["direction"], out["jacobian"]
    narrow = np.dtype(tr.exit_dtype) != np.float64
    if narrow:
        # Narrow exits (a bake's float32: 12 and 24 bytes a beam) are joined beam-major, then
        # gathered by whole rows.
        direction_bm = np.concatenate([dirs[0]] + [d.T for d in dirs[1:]], axis=0, dtype=tr.exit_dtype)
        jacobian_bm = np.concatenate([jacs[0]] + [j.transpose(2, 0, 1) for j in jacs[1:]], axis=0,
                                     dtype=tr.exit_dtype)
    else:
        # Internal exits were collected component-major, (3, k) and (2, 3, k): joined that way
        # (contiguous copies) and transposed once, after the final gather.
        direction_cm = np.concatenate([dirs[0].T] + dirs[1:], axis=1)
        jacobian_cm = np.concatenate([jacs[0].transpose(1, 2, 0)] + jacs[1:], axis=2)
    del dirs, jacs
    cat = {k: np.concatenate(out[k]) for k in _OUT_KEYS if k not in ("direction", "jacobian")}
    paths = None
    if out_path is not None:
        width = max(p.shape[1] for p in out_path)
        paths = np.full((cat["power"].size, width), -1, dtype=np.int8)
        row = 0
        for p in out_path:
            paths[row:row + p.shape[0], :p.shape[1]] = p
            row += p.shape[0]
    # A deterministic order that does not depend on how the work was batched: by incident
    # direction, then by path code.
    order, path_codes, path_index = _sort_beams(cat["source"], cat["code"], tr.n_dir)
    cat = {k: v.take(order) for k, v in cat.items()}
    if narrow:
        cat["direction"] = direction_bm.take(order, axis=0)
        cat["jacobian"] = jacobian_bm.take(order, axis=0)
        del direction_bm, jacobian_bm
    else:
        cat["direction"] = direction_cm.take(order, axis=1).T
        cat["jacobian"] = jacobian_cm.take(order, axis=2).transpose(2, 0, 1)
        del direction_cm, jacobian_cm
    if paths is not None:
        paths = paths[order]
    beams = Beams(source=cat["source"], direction=cat["direction"], power=cat["power"], path=paths,
                  jacobian=cat["jacobian"], code=cat["code"], length=cat["length"],
                  entry_face=cat["entry"], exit_face=cat["exit"])
    return TraceResult(cross_section=tr.cross, beams=beams, truncated=tr.truncated, pruned=tr.pruned,
                       internal_reflections=int(tr.levels.max(initial=0)), path_codes=path_codes,
                       path_index=path_index)


def _sort_beams(source, code, n_dir):
    """The order of beams by ``(source, code)`` (that of ``np.lexsort((code, source))``), the
    distinct codes ascending, and each sorted beam's index into them.

    A stable sort by code, then a stable sort by source, which for fewer than 2¹⁵ directions
    is numpy's radix sort of 16-bit keys: on a 0.25° aspect-3 bake block (480 000 beams)
    14 ms for the order and the codes' ranks together, where ``lexsort`` took 20 ms and the
    bake's ``np.unique`` of the codes 15 ms more.
    """
    by_code = np.argsort(code, kind="stable")
    sorted_codes = code.take(by_code)
    first = np.empty(code.size, dtype=bool)
    first[:1] = True
    np.not_equal(sorted_codes[1:], sorted_codes[:-1], out=first[1:])
    rank = np.cumsum(first)
    rank -= 1
    key = source.take(by_code)
    if n_dir <= np.iinfo(np.int16).max:
        key = key.astype(np.int16)
    then = np.argsort(key, kind="stable")
    return by_code.take(then), sorted_codes[first], rank.take(then)


def deviation_rad(towards_light, direction):
    """Deviation of outgoing travel ``direction`` from the incident travel ``-towards_light``."""
    c = -np.einsum("...k,...k->...", towards_light, direction)
    return np.arccos(np.clip(c, -1.0, 1.0))


def trace_one(aspect, refractive_index, theta_deg, phi_deg, max_internal=None, prune_tol=DEFAULT_PRUNE_TOL):
    """Trace one incident direction given in degrees; returns a JSON-ready dict (the CLI's)."""
    for name, value in (("theta_deg", theta_deg), ("phi_deg", phi_deg)):
        if not math.isfinite(float(value)):
            raise ValueError(f"{name} must be finite, got {value!r}")
    s = direction_from_angles(math.radians(theta_deg), math.radians(phi_deg))[None, :]
    res = trace_beams(aspect, refractive_index, s, max_internal=max_internal, prune_tol=prune_tol)
    order = np.argsort(-res.beams.power, kind="stable")
    beams = [
        {"direction": [float(x) for x in res.beams.direction[i]], "power": float(res.beams.power[i]),
         "path": [int(f) for f in res.beams.path[i] if f >= 0]}
        for i in order
    ]
    return {"cross_section": float(res.cross_section[0]), "beams": beams,
            "truncated": float(res.truncated[0]), "pruned": float(res.pruned[0])}
