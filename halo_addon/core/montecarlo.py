"""Brute-force Monte Carlo halo baseline (Greenler's method), independent of the beam tracer.

Every ray is traced on its own: a crystal orientation drawn from the population's law, a sun
direction drawn uniformly over the solar disk (so the disk blur is exact), an entry point
uniform over the crystal's lit projected area, then at every interface an unpolarised Fresnel
choice — reflect with probability R, else refract; total internal reflection always reflects.
External reflection off the entry face is included. The trace stops when the ray leaves the
crystal or after ``max_interactions`` interface events (those rays are *lost* and reported),
or when it would make more internal reflections than ``scene.max_internal`` (*truncated*).

Normalisation (DESIGN §1)
-------------------------
Every orientation must count in proportion to its cross-section ``A(R)`` along the sun. Here
each ray is **weighted by A(R)** and a population's weights are divided by their sum over all
its rays (a self-normalised estimator, bias O(1/N)), so a population's map is

    p(d) = Σ_i A_i δ(d − d_i) / Σ_i A_i      [1/sr after dividing by the pixel solid angle]

and ``∫ p dΩ + forward_fraction + lost + truncated + filtered = 1`` exactly per population.
Populations mix by their normalised weights; the rays are split over them in proportion to
those weights (largest remainder, at least one each) rather than drawn at random, which
removes the multinomial noise of the split without changing the expectation. Rays leaving
with a deviation below :data:`FORWARD_DEVIATION_RAD` (undeviated through parallel faces) go
to ``forward_fraction`` and never into the map, whatever the path filter.

Path classes (``scene.path_filter``, names of :data:`scene_json.PATH_CLASSES`):
``reflection`` (external reflection), ``60`` (prism face → alternate prism face, no internal
reflection), ``90`` (basal ↔ prism, none), ``internal`` (≥ 1 internal reflection) and the
unfilterable ``parallel`` (prism → opposite prism or basal → basal, none: the forward beam).
Light of classes outside the filter is counted as ``filtered``.

Everything is vectorised over rays in batches; the bounce loop works on the compacted set
of rays still inside. Random numbers come from ``np.random.default_rng`` seeded per
(seed, population, batch, refractive index), so results are reproducible and the geometry
of a batch (orientations, sun jitter, entry points) is shared by all refractive indices.

References
----------
R. Greenler (1980), *Rainbows, Halos, and Glories*, Cambridge University Press (ray-tracing
simulations of halos).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np

from .crystal import HexPrism
from .optics import fresnel_reflectance, reflect, refract
from .orientation import rotations_from_unit_cube
from .runtime import computes
from .conventions import sun_direction

#: Default rays per refractive index when ``n_rays`` is not given: ~3 s at the measured
#: 0.6–0.8 million rays/s on one core; ≈ 3 % relative L1 against a converged map on 1° bins
#: for plates (scene S2), falling as N^−½.
DEFAULT_RAYS = 2_000_000
#: Rays traced together (peak memory measured at ~0.6 kB per ray: ~160 MB per batch).
DEFAULT_BATCH = 2**18
#: Interface events per ray before it is dropped as lost (entry counts as one).
DEFAULT_MAX_INTERACTIONS = 40
#: Exit directions within this angle of the incident travel direction form the forward beam.
FORWARD_DEVIATION_RAD = 1e-9
#: Path-class codes and names (the first four are the filterable ``PATH_CLASSES``).
CLASS_NAMES = ("reflection", "60", "90", "internal", "parallel")
REFLECTION, WEDGE_60, WEDGE_90, INTERNAL, PARALLEL = range(5)
#: Path length assigned to faces the ray moves away from (never the nearest exit).
_NO_HIT = np.inf


@dataclass
class RayBundle:
    """Exit rays of one population at one refractive index.

    Attributes
    ----------
    view_dirs : ndarray, shape (M, 3)
        Viewing directions ``d = −travel`` (world frame) of the rays that left the crystal
        deviated (not forward, not filtered).
    weight : ndarray, shape (M,)
        Power fractions: ``A(R_i) / Σ_all A`` (sums with the fractions below to 1).
    path_class : ndarray of int8, shape (M,)
        Codes into :data:`CLASS_NAMES`.
    deviation_rad : ndarray, shape (M,)
        Angle between the ray's exit and incident travel directions.
    forward_fraction, lost_fraction, truncated_fraction, filtered_fraction : float
        Power fractions of the undeviated beam, rays past ``max_interactions``, rays past
        ``max_internal`` internal reflections, and deviated light outside the path filter.
    class_fractions : dict
        Power fraction per path class name (forward beam included under its class).
    n_rays : int
    """

    view_dirs: np.ndarray
    weight: np.ndarray
    path_class: np.ndarray
    deviation_rad: np.ndarray
    forward_fraction: float
    lost_fraction: float
    truncated_fraction: float
    filtered_fraction: float
    class_fractions: dict = field(default_factory=dict)
    n_rays: int = 0


def _face_frames(prism):
    """Per-face parametrisations: prism faces ``o + a·e1 + b·e2`` (rectangles), basal faces
    as six triangles ``(centre, v_k, v_k+1)``."""
    quads = np.stack(prism.face_vertices[:6])  # (6, 4, 3)
    origin, e1, e2 = quads[:, 0], quads[:, 1] - quads[:, 0], quads[:, 3] - quads[:, 0]
    hexagons = np.stack(prism.face_vertices[6:])  # (2, 6, 3)
    centres = hexagons.mean(axis=1)
    t1 = hexagons - centres[:, None, :]
    t2 = np.roll(hexagons, -1, axis=1) - centres[:, None, :]
    return origin, e1, e2, centres, t1, t2


def _entry_points(prism, face, rng):
    """Uniform random points on the given faces of ``prism`` (crystal frame), shape (N, 3)."""
    origin, e1, e2, centres, t1, t2 = _face_frames(prism)
    n = face.shape[0]
    a, b, c = rng.random(n), rng.random(n), rng.random(n)
    pos = np.empty((n, 3))
    side = face < 6
    fs = face[side]
    pos[side] = origin[fs] + a[side, None] * e1[fs] + b[side, None] * e2[fs]
    basal = ~side
    if np.any(basal):
        fb = face[basal] - 6
        k = np.minimum((c[basal] * 6).astype(np.intp), 5)  # one of six equal triangles
        s, t = a[basal], b[basal]
        fold = s + t > 1.0
        s, t = np.where(fold, 1.0 - s, s), np.where(fold, 1.0 - t, t)
        pos[basal] = centres[fb] + s[:, None] * t1[fb, k] + t[:, None] * t2[fb, k]
    return pos


def _jittered_sun(sun, n, rng):
    """Unit vectors towards points drawn uniformly (in solid angle) over the solar disk, (n, 3)."""
    s = sun_direction(sun.elevation_rad, sun.azimuth_rad)
    half = 0.5 * float(sun.disk_diameter_rad)
    if half <= 0.0:
        return np.broadcast_to(s, (n, 3)).copy()
    e1 = np.cross(s, [0.0, 0.0, 1.0] if abs(s[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1)
    cos_t = 1.0 - rng.random(n) * (1.0 - np.cos(half))
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * np.pi * rng.random(n)
    return cos_t[:, None] * s + sin_t[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)


def _classify(entry_face, exit_face, n_internal):
    """Path class of refracted exits (codes of :data:`CLASS_NAMES`)."""
    cls = np.full(entry_face.shape, INTERNAL, dtype=np.int8)
    direct = n_internal == 0
    both_side = (entry_face < 6) & (exit_face < 6)
    both_basal = (entry_face >= 6) & (exit_face >= 6)
    step = np.mod(exit_face - entry_face, 6)
    cls[direct & both_side & (step == 3)] = PARALLEL
    cls[direct & both_side & (step != 3)] = WEDGE_60  # adjacent faces (120°) always reflect totally
    cls[direct & both_basal] = PARALLEL
    cls[direct & ~both_side & ~both_basal] = WEDGE_90
    return cls


@dataclass
class _BatchGeometry:
    rotations: np.ndarray  # (N, 3, 3)
    towards_sun: np.ndarray  # (N, 3) world
    cross_section: np.ndarray  # (N,)
    entry_face: np.ndarray  # (N,)
    entry_point: np.ndarray  # (N, 3) crystal frame
    travel: np.ndarray  # (N, 3) crystal frame incident travel direction


def _batch_geometry(prism, orientation, sun, n, rng):
    rotations = rotations_from_unit_cube(orientation, rng.random((n, 3)))
    towards_sun = _jittered_sun(sun, n, rng)
    s_crystal = np.einsum("nji,nj->ni", rotations, towards_sun)  # Rᵀ s
    projected = prism.face_projected_areas(s_crystal)  # (N, 8)
    cumulative = np.cumsum(projected, axis=1)
    area = cumulative[:, -1]
    pick = rng.random(n) * area
    face = np.argmax(cumulative > pick[:, None], axis=1)
    point = _entry_points(prism, face, rng)
    return _BatchGeometry(rotations, towards_sun, area, face, point, -s_crystal)


def _trace(prism, geometry, n, rng, max_interactions, max_internal):
    """Trace one batch at refractive index ``n``.

    Returns
    -------
    travel_world : (N, 3) exit travel directions (zeros for rays that did not exit)
    status : (N,) int8: class code for exits, −1 lost, −2 truncated
    """
    normals, offsets = prism.normals, prism.offsets
    N = geometry.cross_section.shape[0]
    exit_dir = np.zeros((N, 3))
    status = np.full(N, -1, dtype=np.int8)

    d = geometry.travel
    f = geometry.entry_face
    nf = normals[f]
    cos_i = -np.einsum("ij,ij->i", d, nf)
    r = fresnel_reflectance(cos_i, n)
    bounce = rng.random(N) < r
    exit_dir[bounce] = reflect(d[bounce], nf[bounce])
    status[bounce] = REFLECTION
    inside = np.nonzero(~bounce)[0]
    d, _ = refract(d[inside], nf[inside], n)
    pos = geometry.entry_point[inside]
    entry = f[inside]
    n_internal = np.zeros(inside.shape[0], dtype=np.int32)
    inv_n = 1.0 / n
    normals_t = np.ascontiguousarray(normals.T)
    for _ in range(max_interactions - 1):
        if inside.size == 0:
            break
        denom = d @ normals_t  # (M, 8): cosines with the outward normals
        numer = offsets - pos @ normals_t
        ahead = denom > 1e-12
        t = np.full(denom.shape, _NO_HIT)
        np.divide(np.maximum(numer, 0.0), denom, out=t, where=ahead)
        k = np.argmin(t, axis=1)
        rows = np.arange(k.shape[0])
        pos += t[rows, k][:, None] * d
        cos_k = denom[rows, k]
        refl = rng.random(k.shape[0]) < fresnel_reflectance(cos_k, inv_n)
        out = np.nonzero(~refl)[0]
        t_out, _ = refract(d[out], normals[k[out]], inv_n)
        idx = inside[out]
        exit_dir[idx] = t_out
        status[idx] = _classify(entry[out], k[out], n_internal[out])
        keep = refl
        if max_internal is not None:
            over = refl & (n_internal + 1 > max_internal)
            status[inside[over]] = -2
            keep = refl & ~over
        keep = np.nonzero(keep)[0]
        kk = k[keep]
        d = d[keep]
        d -= (2.0 * cos_k[keep])[:, None] * normals[kk]  # mirror reflection at face kk
        inside, pos, entry, n_internal = inside[keep], pos[keep], entry[keep], n_internal[keep] + 1
    travel_world = np.einsum("nij,nj->ni", geometry.rotations, exit_dir)
    return travel_world, status


def _split(total, weights):
    """Largest-remainder split of ``total`` rays by ``weights`` (each part ≥ 1)."""
    w = np.asarray(weights, dtype=float)
    share = total * w / w.sum()
    counts = np.floor(share).astype(np.int64)
    rest = int(total - counts.sum())
    if rest > 0:
        counts[np.argsort(-(share - counts))[:rest]] += 1
    return np.maximum(counts, 1)


def _filter_codes(path_filter):
    if path_filter is None:
        return None
    unknown = [p for p in path_filter if p not in CLASS_NAMES[:4]]
    if unknown:
        raise ValueError(f"unknown path class {unknown[0]!r} (allowed: {', '.join(CLASS_NAMES[:4])})")
    return np.array([CLASS_NAMES.index(p) for p in path_filter], dtype=np.int8)


class _Tally:
    """Per-population, per-index accumulator of A-weighted power."""

    def __init__(self):
        self.total = 0.0
        self.forward = 0.0
        self.lost = 0.0
        self.truncated = 0.0
        self.filtered = 0.0
        self.classes = np.zeros(len(CLASS_NAMES))

    def fractions(self):
        t = self.total if self.total > 0 else 1.0
        return dict(
            forward_fraction=self.forward / t,
            lost_fraction=self.lost / t,
            truncated_fraction=self.truncated / t,
            filtered_fraction=self.filtered / t,
            class_fractions={name: float(v / t) for name, v in zip(CLASS_NAMES, self.classes)},
        )


def _process(geometry, travel_world, status, codes, tally):
    """Book-keep one traced batch; returns (view_dirs, A-weights, classes, deviation) for the map."""
    a = geometry.cross_section
    tally.total += float(a.sum())
    tally.lost += float(a[status == -1].sum())
    tally.truncated += float(a[status == -2].sum())
    exited = status >= 0
    incident = -geometry.towards_sun[exited]
    travel = travel_world[exited]
    cls = status[exited]
    w = a[exited]
    tally.classes += np.bincount(cls, weights=w, minlength=len(CLASS_NAMES))
    cross = np.linalg.norm(np.cross(travel, incident), axis=1)
    dot = np.einsum("ij,ij->i", travel, incident)
    deviation = np.arctan2(cross, dot)
    forward = deviation < FORWARD_DEVIATION_RAD
    tally.forward += float(w[forward].sum())
    keep = ~forward
    if codes is not None:
        passed = np.isin(cls, codes)
        tally.filtered += float(w[keep & ~passed].sum())
        keep &= passed
    return -travel[keep], w[keep], cls[keep], deviation[keep]


def _batches(count, batch_size):
    done = 0
    while done < count:
        m = min(batch_size, count - done)
        yield m
        done += m


def _rng(seed, *keys):
    return np.random.default_rng([int(seed), *map(int, keys)])


def trace_population(population, sun, n, n_rays, seed=0, max_interactions=DEFAULT_MAX_INTERACTIONS, max_internal=None, path_filter=None, batch_size=DEFAULT_BATCH):
    """Trace ``n_rays`` rays through one population and return the exit rays (for analysis).

    Parameters
    ----------
    population : Population
    sun : Sun
    n : float
        Refractive index of ice.
    n_rays : int
    seed : int
    max_interactions : int
        Interface events before a ray is dropped as lost.
    max_internal : int or None
        Internal reflections allowed (None = no cap).
    path_filter : sequence of str or None
        Path classes kept (names of ``PATH_CLASSES``); None keeps all.
    batch_size : int

    Returns
    -------
    RayBundle
        Weights are power fractions of the intercepted light.
    """
    prism = HexPrism(population.aspect)
    codes = _filter_codes(path_filter)
    tally = _Tally()
    parts = []
    for b, m in enumerate(_batches(int(n_rays), batch_size)):
        geometry = _batch_geometry(prism, population.orientation, sun, m, _rng(seed, 0, b))
        travel, status = _trace(prism, geometry, n, _rng(seed, 0, b, 1), max_interactions, max_internal)
        parts.append(_process(geometry, travel, status, codes, tally))
    view, w, cls, dev = (np.concatenate(x) for x in zip(*parts))
    total = tally.total if tally.total > 0 else 1.0
    return RayBundle(view_dirs=view, weight=w / total, path_class=cls, deviation_rad=dev, n_rays=int(n_rays), **tally.fractions())


@computes
def render_montecarlo(scene, projection, n_values, n_rays=None, seed=0, max_interactions=DEFAULT_MAX_INTERACTIONS, batch_size=DEFAULT_BATCH):
    """Render phase-function maps by brute-force Monte Carlo ray tracing.

    Parameters
    ----------
    scene : Scene
        Sun (the disk is sampled exactly), populations (mixed by normalised weight),
        ``max_internal`` and ``path_filter``.
    projection : projection object
        Any of :mod:`halo_addon.core.projection` (``splat(d, w, mode="nearest")``).
    n_values : array_like, shape (L,)
        Refractive indices.
    n_rays : int, optional
        Rays per refractive index, split over the populations by weight; default
        :data:`DEFAULT_RAYS`.
    seed : int
    max_interactions : int
        Interface events per ray before it is dropped (reported as ``lost_fraction``).
    batch_size : int

    Returns
    -------
    MethodResult
        ``maps`` (L, H, W) float32 phase functions in 1/sr (pixel means: power fraction per
        pixel over its solid angle; the solar disk included); ``forward_fraction`` (L,);
        ``info`` with ``rays_per_s``, ``lost_fraction``, ``truncated_fraction``,
        ``filtered_fraction`` (each (L,) lists), ``class_fractions`` and the settings.
    """
    from .render import MethodResult

    n_values = np.atleast_1d(np.asarray(n_values, dtype=float))
    n_rays = DEFAULT_RAYS if n_rays is None else int(n_rays)
    if n_rays < 1:
        raise ValueError(f"n_rays must be >= 1, got {n_rays}")
    if int(max_interactions) < 1:
        raise ValueError(f"max_interactions must be >= 1, got {max_interactions}")
    codes = _filter_codes(scene.path_filter)
    weights = np.array([p.weight for p in scene.populations], dtype=float)
    weights = weights / weights.sum()
    counts = _split(n_rays, weights)
    L = n_values.shape[0]
    acc = np.zeros((L, len(scene.populations), projection.height, projection.width))
    tallies = [[_Tally() for _ in scene.populations] for _ in range(L)]
    start = time.perf_counter()
    for k, pop in enumerate(scene.populations):
        prism = HexPrism(pop.aspect)
        for b, m in enumerate(_batches(int(counts[k]), batch_size)):
            geometry = _batch_geometry(prism, pop.orientation, scene.sun, m, _rng(seed, k, b))
            for l, n in enumerate(n_values):
                travel, status = _trace(prism, geometry, float(n), _rng(seed, k, b, 1 + l), max_interactions, scene.max_internal)
                view, w, _, _ = _process(geometry, travel, status, codes, tallies[l][k])
                acc[l, k] += projection.splat(view, w, mode="nearest")
    elapsed = time.perf_counter() - start
    maps = np.zeros((L, projection.height, projection.width))
    forward = np.zeros(L)
    summary = {key: np.zeros(L) for key in ("lost_fraction", "truncated_fraction", "filtered_fraction")}
    class_fractions = []
    for l in range(L):
        classes = dict.fromkeys(CLASS_NAMES, 0.0)
        for k in range(len(scene.populations)):
            t = tallies[l][k]
            maps[l] += weights[k] * acc[l, k] / (t.total if t.total > 0 else 1.0)
            fr = t.fractions()
            forward[l] += weights[k] * fr["forward_fraction"]
            for key in summary:
                summary[key][l] += weights[k] * fr[key]
            for name in CLASS_NAMES:
                classes[name] += weights[k] * fr["class_fractions"][name]
        class_fractions.append(classes)
    total_rays = int(counts.sum()) * L
    info = {
        "method": "montecarlo",
        "n_rays": int(counts.sum()),
        "n_rays_total": total_rays,
        "rays_per_population": [int(c) for c in counts],
        "seed": int(seed),
        "max_interactions": int(max_interactions),
        "elapsed_s": elapsed,
        "rays_per_s": total_rays / elapsed if elapsed > 0 else float("inf"),
        "weighting": "each ray weighted by its orientation's cross-section A(R), normalised by the population's sum of A",
        "class_fractions": class_fractions,
        **{key: value.tolist() for key, value in summary.items()},
    }
    return MethodResult(maps=maps.astype(np.float32), forward_fraction=forward, info=info)
