"""The ``table`` method: halo maps from the 3-D incidence tables, deterministic, no random numbers.

Per population the phase function is (DESIGN §1)

    p(d) = ∫ P(R) A(R) Σ_b w_b(R) δ(d + R e_b(R)) dR / ∫ P(R) A(R) dR,

with ``A`` the crystal's cross-section towards the sun and ``w_b``, ``e_b`` the power and exit
direction of beam b at the sun direction in the crystal frame, ``s_c = Rᵀ s``. The tables give
``w_b`` and ``e_b`` at cell centres with their first derivatives, so inside a cell both can be
linear in (θ, φ): this is the paper's intensity ratio carried to first order in 3-D. The
lattice goes one step further for ``e_b``, which the beam's path fixes in closed form
(:mod:`.exit_geometry`).

``random`` crystals (uniform over SO(3))
    ``s_c`` is uniform on the sphere and the map depends on the deviation D alone. Every table
    cell maps, through the linear model, onto a trapezoidal distribution of D (the sum of two
    uniform ones, one per cell side) which is splatted exactly onto a fine deviation grid:
    pixel-integrated and finite at the minimum-deviation caustic (DESIGN §2). The solar disk
    is a 1-D convolution with the disk's chord profile; pixels take the profile averaged over
    their angular extent.
every other law
    A scrambled Sobol' net in the unit cube (:mod:`.lattice`: randomised quasi-Monte Carlo,
    seeded per call, see :func:`lattice_seeds`; a spectral call's wavelengths share it through
    one more coordinate) is sent through the law's inverse CDFs
    (:func:`orientation.rotations_from_unit_cube`); each orientation looks up the
    table cell of ``s_c`` (reduced by the D6h symmetry), evaluates all its beams — powers to
    first order, exit directions exactly from the path (:mod:`.exit_geometry`) — and splats
    them bilinearly into the projection, weighted by the cross-section. The solar
    disk is an exact spherical convolution on equirect maps and a jitter of the sun direction
    over the disk (two more lattice dimensions) for other projections.

The forward beam (through parallel faces, deviation 0) is left out of the maps and reported as
``forward_fraction``.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import math
import time

import numpy as np

from .beams import direction_from_angles
from .conventions import N_FACES, sun_direction
from .crystal import HexPrism
from .lattice import scramble_digits, scrambled_sobol, sobol_digits
from .runtime import OrderedTasks, computes
from .scene import PATH_CLASSES
from .table3d import TableCache, TableSpec, forward_from_dots, reduce_to_domain

#: Deviation grid step of the ``random`` profile, radians (0.005°: 50× finer than a map pixel).
PROFILE_STEP_RAD = math.radians(0.005)
#: Largest deviation spread one table cell may have in the linear model (grazing exits).
MAX_CELL_SPREAD_RAD = math.radians(20.0)
#: Seed of the lattice scrambles (:func:`lattice_seeds`): renders are deterministic.
LATTICE_SEED = 20261214
#: Fewest lattice orientations one refractive index of a spectral scene gets.
MIN_ORIENTATIONS_PER_INDEX = 1 << 15
#: A mixed spectral render's joint lattice gives wavelength l the share
#: ``floor / L + (1 − floor) · ‖mix[l]‖₂ / Σ_k ‖mix[k]‖₂`` of its points
#: (:func:`lattice_wavelength_edges`), this being the floor. The channels' variance is
#: Σ_l mix[l, c]² σ_l² / n_l: for equal σ_l, ``n_l ∝ ‖mix[l]‖₂`` minimises its sum over the
#: channels (Neyman allocation), and the floor keeps every wavelength's map, and its forward
#: fraction, estimated. S6's 16 sRGB weights (390–780 nm): each channel's variance 0.65–0.70
#: of the equal split's (0.60–0.64 with no floor).
WAVELENGTH_SHARE_FLOOR = 0.25
#: The shares' bin edges are multiples of 2^-bits (at least 16 units per wavelength): each bin
#: is a union of elementary intervals of the wavelength coordinate, so its points keep the net's
#: stratification in the other coordinates.
WAVELENGTH_EDGE_BITS = 10
#: Orientations per chunk when splatting (bounds memory: about 100 beams each).
ORIENTATION_CHUNK = 1 << 15

#: Elements per block when a wavelength's lattice buffer is mixed into the colour channels
#: (:meth:`_SplatBuffer.drain_into`): a block of it and of its product stay in cache for the C
#: channels' additions and its zeroing (8 M elements into 3 channels, 20 alternating rounds on
#: this 2-core VM, 2026-12-25: 60 ms in whole-span passes, 35–40 ms in blocks of 2^14–2^18).
MIX_BLOCK = 1 << 16


#: Oriented maps are splatted bilinearly onto a grid this many times finer, convolved with the
#: solar disk there, then binned by solid angle (DESIGN §1 asks for pixel means). The fine grid
#: still blurs: the splat's tent (variance 1/6 fine pixel² per axis) and the disk convolution's
#: constant pixels (1/12). Against the closed-form subsun of tilted plates (disk by quadrature,
#: tests/test_closed_form_subsun.py), the window's relative L1 at 0.25° pixels went, for
#: (σ, sun) = (0.5°, 10°) / (1°, 20°) / (2°, 30°): 6.60 / 1.91 / 0.82 % at 2×, 3.14 / 0.94 / 0.52 %
#: at 3×, 1.85 / 0.58 / 0.41 % at 4× — the same for the lattice at 0.5° and 1° tables and 2^19 or
#: 2^21 orientations, so the benchmark's references, sharing the grid, could not see it. 3×
#: cost S2 (0.5°, 2^19) 13 % more CPU and 279 → 519 MiB peak with the disk kernel counted
#: (2026-12-22); 4× (REFERENCE_SUPERSAMPLE) +14 % CPU again and 942 MiB. Pixel-mean maps from the random
#: profile (:func:`profile_to_projection`) are exact and take no fine grid. Since 2026-12-25 that
#: blur is taken out with the disk (TableQuality.splat_deblur): 1.17 / 0.45 % at 3×, 2.47 / 0.77 %
#: at 2× for the first two cases — 3× stays the default for such narrow laws; S6 (σ 1° laws under
#: the sun's blur) reads the same on 2× (0.469 against 0.474 %) for 0.85× the time.
DEFAULT_SUPERSAMPLE = 3
#: The fine grid of the reference preset and of the benchmark's references (942 MiB peak for S2
#: at 1440 × 720): the benchmarked points, on DEFAULT_SUPERSAMPLE, carry their grid's error.
REFERENCE_SUPERSAMPLE = 4

#: How oriented populations are integrated: ``lattice`` (the orientation lattice, every law and
#: projection; the default) or ``cone`` (:mod:`render_cone`: exact along the turn about the
#: sun, for laws set by the c-axis alone — plates, columns — on equirect maps). Measured on S2
#: against 2^24 Monte Carlo rays (notes in README): the cone converges in the table cell
#: (0.67 % at 1°, 0.20 % at 0.5° against its own 0.25°) but its polar grid blurs sharp
#: features (subsun peak 3 % low), so it is opt-in. (Since then the plates' tilt cusp is
#: resolved: S2 at 0.5° 0.545 % against its 2^22 reference, render_cone.ConeSettings.) With
#: ``cone`` chosen, populations it does not cover (other laws, or a projection other than
#: equirect, or a kind left out of ``TableQuality.cone_kinds``) use the lattice:
#: ``info["integrators"]`` names, per oriented population and refractive index, which one ran.
INTEGRATORS = ("lattice", "cone")
#: How the lattice evaluates a beam's exit direction inside its table cell: ``exact`` (the
#: path's refraction-reflection-refraction in closed form, :mod:`.exit_geometry`; the default)
#: or ``linear`` (the table's first-order model, the paper's intensity ratio carried to first
#: order). Measured at 1° tables against 0.25° ones on a common lattice with every beam
#: evaluated (standard metric): S2 0.56 → 0.43 %, S3 0.64 → 0.41 %, S4 0.69 → 0.28 %; at 0.5°
#: 0.16 → 0.12, 0.21 → 0.15, 0.19 → 0.094 %. Powers stay first order in both.
EXIT_MODELS = ("exact", "linear")


#: Beam tiers by power: (lower bound, stride). A beam carrying at least the bound is evaluated
#: for every ``stride``-th lattice orientation with its weight × stride. Faint beams spread their
#: light widely, so fewer samples suffice (at the S2 plates' 1° table: 73% of the beams carry
#: 1.3% of the power below 1e-3, 90% carry 7.7% below 1e-2). But beams of 1e-4 to 1e-2 draw
#: sharp features too (Parry arcs, subparhelia): against references that thin nothing, at
#: (0.5°, 2^19) the former strides 1/4/32 scored S2 0.485 % and S4 0.785 %, these 0.215 % and
#: 0.576 % for 1.1–1.3× the render time (every beam at every orientation: 0.19 % / 0.54 % for
#: 2.4×). Measured on the project machine with a reference build running beside it.
BEAM_TIERS = ((1e-2, 1), (1e-3, 2), (1e-4, 16), (0.0, 64))
#: No thinning: every beam at every orientation.
EXACT_TIERS = ((0.0, 1),)


@dataclass(frozen=True)
class TableQuality:
    """Settings of the ``table`` method.

    Attributes
    ----------
    table_resolution_deg : float
        Cell size of the incidence table.
    orientations : int
        Lattice orientations per oriented population and refractive index.
    integrator : str
        One of :data:`INTEGRATORS`.
    beam_tiers : tuple of (float, int) or None
        The lattice's beam thinning, ``((lower power, stride), ...)`` from the brightest tier
        down, the last with lower bound 0 (see :data:`BEAM_TIERS`, the default when None);
        :data:`EXACT_TIERS` evaluates every beam at every orientation (the references).
    lattice_offset : int
        A call's lattice is scrambled with ``lattice_seeds(lattice_offset)`` (its wavelengths
        share it, each taking its bin of the lattice's wavelength coordinate): renders with
        different offsets are independent replicates (a yardstick that must not share the
        lattice of what it judges).
    exit_model : str
        One of :data:`EXIT_MODELS` (the lattice's exit directions).
    cone_kinds : tuple of str or None
        With ``integrator="cone"``: the law kinds the cone integrates (None: every kind it
        covers, :data:`render_cone.CONE_KINDS`); the other laws use the lattice. A mixture of
        plates and columns can so take the lattice for its plates and the cone for its columns.
    cone_settings : tuple of (str, value)
        :class:`render_cone.ConeSettings` fields that differ from its defaults (the references
        refine the cone's polar grid this way).
    cone_wavelengths : int or None
        With ``integrator="cone"`` and a render that mixes its wavelengths (``mix``): the cone
        computes its polar maps at this many of the render's wavelengths (where the mixing
        weights make interpolation error cost most) and takes the others by linear
        interpolation in the refractive index, folded into the mixing weights
        (:func:`cone_wavelength_weights`; S6 at 5 of 16: 0.868 → 0.672 % against evenly spread
        nodes, standard metric, 1° tables, lattice 2^20 for the plates). None (default):
        every wavelength. The cone's cost is per wavelength and its result noise-free, so it
        is where dropping wavelengths pays; the lattice already shares one budget among them.
    supersample : int
        Oriented maps are splatted on a grid this many times finer each way, convolved with the
        solar disk there and binned (:data:`DEFAULT_SUPERSAMPLE`; the reference preset
        :data:`REFERENCE_SUPERSAMPLE`).
    random_table_resolution_deg : float or None
        Cell of the tables of randomly oriented populations (None: ``table_resolution_deg``).
        Their render takes the table's radial profile only, whose cost does not depend on the
        cell, so a finer cell costs its bake once (then the profile is cached on disk, the
        table not kept: :func:`random_profile_cached`). The ``final`` preset's 0.5° against its
        1° cell: S1 (random columns) 0.373 → 0.112 % at the standard metric, render time the same.
    lattice_table_resolution_deg : float or None
        Cell of the tables of oriented populations the lattice integrates (None:
        ``table_resolution_deg``, which the cone's populations keep). The lattice's cost is per
        orientation and beam, not per table cell, so a finer cell costs its bake and memory
        (a 0.5° table holds about 4× a 1° one) but not render time; the cone's cost grows with
        the cell count. S6 (plates on the lattice at 2^21, columns on the cone at 1°, 5 nodes):
        plates 1° → 0.5°: 0.485 → 0.428 %, the same CPU time (2026-12-22).
    wavelength_share_floor : float
        With ``mix``: the joint lattice's wavelengths take shares of its points by their weight
        in the channels, each at least this fraction of an equal share
        (:data:`WAVELENGTH_SHARE_FLOOR`, the default; 1 splits the points equally).
    splat_deblur : bool
        Take the fine grid's splat blur out of the oriented map as the solar disk is convolved
        (equirect maps with a disk): a bilinear splat read as pixel means spreads every point by
        ¼ pixel² per axis (:data:`maps.SPLAT_BLUR_PX2`), removed to second order by three
        conservative taps per axis (:func:`maps.convolve_solar_disk`), at no cost to speak of.
        The blur is what a coarser fine grid costs: S6 (cone 5 λ on 1° with 0.8° parts and
        coarse α grids, plates' lattice 2^20 on 0.5°; standard metric against its 4× reference,
        2026-12-25): 3× grid 0.483 → 0.474 %, 2× grid 0.577 → 0.469 %, the 2× grid 0.85× the
        3×'s wall time. Against the closed-form subsun of tilted plates (tests/test_closed_form_subsun.py,
        0.5° tables; lattice at 2^18 / cone): σ 0.5°, sun 10°: 3× 3.37 → 1.17 % / 3.74 → 1.66 %,
        2× 6.81 → 2.47 %; σ 1°, sun 20°: 3× 1.06 → 0.45 % / 1.32 → 0.92 %. On by default; the
        benchmark's references (4×) were built without it and keep it off (bench.reference).
    """

    name: str = "final"
    table_resolution_deg: float = 1.0
    orientations: int = 1 << 19
    integrator: str = "lattice"
    beam_tiers: tuple | None = None
    lattice_offset: int = 0
    exit_model: str = "exact"
    cone_kinds: tuple | None = None
    cone_settings: tuple = ()
    cone_wavelengths: int | None = None
    supersample: int = DEFAULT_SUPERSAMPLE
    random_table_resolution_deg: float | None = None
    lattice_table_resolution_deg: float | None = None
    wavelength_share_floor: float = WAVELENGTH_SHARE_FLOOR
    splat_deblur: bool = True

    def random_resolution_deg(self):
        """The table cell of randomly oriented populations, degrees."""
        r = self.random_table_resolution_deg
        return float(self.table_resolution_deg if r is None else r)

    def lattice_resolution_deg(self):
        """The table cell of oriented populations on the lattice, degrees."""
        r = self.lattice_table_resolution_deg
        return float(self.table_resolution_deg if r is None else r)

    def table_spec(self, population, refractive_index, max_internal, is_equirect=True):
        """The table a population renders from at this quality: random laws on their cell, the
        lattice's laws on theirs, the cone's on ``table_resolution_deg`` (:func:`uses_cone`, which
        depends on the projection)."""
        if population.orientation.kind == "random":
            cell = self.random_resolution_deg()
        elif uses_cone(population, self, is_equirect):
            cell = float(self.table_resolution_deg)
        else:
            cell = self.lattice_resolution_deg()
        return TableSpec(population.aspect, float(refractive_index), cell, max_internal)

    def __post_init__(self):
        for field in ("random_table_resolution_deg", "lattice_table_resolution_deg"):
            r = getattr(self, field)
            if r is not None and not (isinstance(r, (int, float, np.integer, np.floating)) and math.isfinite(r)
                                      and r > 0.0):
                raise ValueError(f"{field} must be None or a positive number, got {r!r}")
        f = self.wavelength_share_floor
        if not (isinstance(f, (int, float, np.integer, np.floating)) and 0.0 < f <= 1.0):
            raise ValueError(f"wavelength_share_floor must be in (0, 1], got {f!r}")
        if not isinstance(self.splat_deblur, (bool, np.bool_)):
            raise ValueError(f"splat_deblur must be True or False, got {self.splat_deblur!r}")
        if not (isinstance(self.supersample, (int, np.integer)) and 1 <= self.supersample <= 8):
            raise ValueError(f"supersample must be an integer in 1…8, got {self.supersample!r}")
        if self.cone_wavelengths is not None and not (isinstance(self.cone_wavelengths, (int, np.integer))
                                                      and self.cone_wavelengths >= 2):
            raise ValueError(f"cone_wavelengths must be None or an integer ≥ 2, got {self.cone_wavelengths!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        if self.exit_model not in EXIT_MODELS:
            raise ValueError(f"exit_model must be one of {EXIT_MODELS}, got {self.exit_model!r}")
        if self.beam_tiers is not None:
            object.__setattr__(self, "beam_tiers", check_beam_tiers(self.beam_tiers))
        if not (isinstance(self.lattice_offset, (int, np.integer)) and self.lattice_offset >= 0):
            raise ValueError(f"lattice_offset must be an integer ≥ 0, got {self.lattice_offset!r}")
        if self.cone_kinds is None and not self.cone_settings:
            return
        from .render_cone import CONE_KINDS, ConeSettings  # not at import: the presets below are built first

        if self.cone_kinds is not None:
            kinds = tuple(self.cone_kinds)
            if not kinds or any(k not in CONE_KINDS for k in kinds):
                raise ValueError(f"cone_kinds must be a non-empty tuple of {CONE_KINDS}, got {self.cone_kinds!r}")
            object.__setattr__(self, "cone_kinds", kinds)
        try:
            pairs = tuple((str(k), v) for k, v in self.cone_settings)
            ConeSettings(**dict(pairs))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"cone_settings must be (ConeSettings field, value) pairs, got {self.cone_settings!r}") from exc
        object.__setattr__(self, "cone_settings", pairs)

    def cone(self):
        """The :class:`render_cone.ConeSettings` in use (None: its defaults)."""
        from .render_cone import ConeSettings

        return ConeSettings(**dict(self.cone_settings)) if self.cone_settings else None

    @property
    def tiers(self):
        """The beam tiers in use."""
        return BEAM_TIERS if self.beam_tiers is None else self.beam_tiers


#: Refractive-index change that moves the 22° halo's inner edge by one solar-disk diameter
#: (dD_min/dn = 1/√(1 − n²/4) = 1.33 rad at n = 1.31: 0.53° ↔ 0.0070): the scale at which
#: holding a map at a neighbour's index costs as much as interpolating across an interval
#: (:func:`cone_wavelength_weights`).
CONE_HOLD_DN = 0.0070


#: The cone's wavelength nodes in the add-on's fixed-quality spectral bakes (Preview, Final with
#: a cone integrator; TableQuality.cone_wavelengths). S6 (16 wavelengths, 1° tables, the plates'
#: lattice at 2^20, standard metric): 0.672 % at 5 nodes in 15.7 CPU-s, 0.624 % at all 16 in 35 s
#: (random crystals on 1° tables; on 0.5°, the Final preset's: 0.565 % in 15.9 s, 0.515 % in 32.8 s).
CONE_WAVELENGTH_NODES = 5


def cone_wavelength_weights(n_values, count, importance=None):
    """Linear interpolation in the refractive index from ``count`` of ``n_values``: (L, L) ``h``.

    Row l holds the weights of map l on the node wavelengths (columns of the others are 0):
    ``map_l ≈ Σ_g h[l, g] map_g``; between two nodes a wavelength's weights are its fraction of
    their refractive-index interval, beyond the end nodes it takes the nearest. The identity
    when ``count`` is None or ≥ L, or when the indices are not monotonic (then no interval is
    defined).

    Nodes: without ``importance``, ``count`` indices spread evenly over 0 … L − 1, the ends
    included. With ``importance`` (L,), e.g. ``Σ_c |mix[l, c]|``, the nodes minimise the
    importance-weighted interpolation error over every choice (dynamic programming):
    ``(n_l − n_a)(n_b − n_l)`` inside an interval (second order: two shifted images of a
    feature blend into one) and ``|n_l − n_node| · CONE_HOLD_DN`` beyond the end nodes (first
    order). Colour weights put them where the eye's weights are — S6's 16 wavelengths over
    390–780 nm carry 0.3 % of their summed |weight| beyond 680 nm (4 of them), where evenly
    spread nodes spent a fifth to a quarter of their count.
    """
    n = np.asarray(n_values, dtype=float)
    size = n.size
    d = np.diff(n)
    if count is None or count >= size or not (np.all(d > 0) or np.all(d < 0)):
        return np.eye(size)
    if importance is None:
        nodes = np.unique(np.round(np.linspace(0, size - 1, int(count))).astype(int))
    else:
        nodes = _cone_nodes(n, int(count), np.abs(np.asarray(importance, dtype=float)))
    h = np.zeros((size, size))
    h[:nodes[0] + 1, nodes[0]] = 1.0
    h[nodes[-1]:, nodes[-1]] = 1.0
    for a, b in zip(nodes[:-1], nodes[1:]):  # per node interval
        t = (n[a:b + 1] - n[a]) / (n[b] - n[a])
        h[a:b + 1, a] = 1.0 - t
        h[a:b + 1, b] = t
    return h


def _cone_nodes(n, count, imp):
    """The ``count`` node indices of least weighted interpolation error (cone_wavelength_weights)."""
    size = n.size
    if imp.shape != (size,) or not np.all(np.isfinite(imp)):
        raise ValueError(f"importance must be {size} finite weights, got shape {imp.shape}")
    count = max(1, count)
    dn = np.abs(n[:, None] - n[None, :])  # |n_i − n_j|
    # inner[a, b]: Σ_{a<l<b} imp_l |n_l − n_a| |n_b − n_l|
    inner = np.zeros((size, size))
    for a in range(size):
        for b in range(a + 2, size):
            ls = np.arange(a + 1, b)
            inner[a, b] = float(np.sum(imp[ls] * dn[ls, a] * dn[b, ls]))
    head = np.array([float(np.sum(imp[:a] * dn[:a, a])) for a in range(size)]) * CONE_HOLD_DN
    tail = np.array([float(np.sum(imp[b + 1:] * dn[b + 1:, b])) for b in range(size)]) * CONE_HOLD_DN
    step = np.where(np.triu(np.ones((size, size), dtype=bool), 1), inner, np.inf)  # node a, then b > a
    best = head.copy()  # one node, the last at b
    back = []
    for _ in range(count - 1):
        total = best[:, None] + step
        arg = np.argmin(total, axis=0)
        back.append(arg)
        best = total[arg, np.arange(size)]
    last = int(np.argmin(best + tail))
    nodes = [last]
    for arg in reversed(back):
        nodes.append(int(arg[nodes[-1]]))
    return np.array(nodes[::-1], dtype=int)


def check_beam_tiers(tiers):
    """``tiers`` as a tuple of (float, int) pairs: lower bounds falling to 0, strides ≥ 1."""
    try:
        out = tuple((float(lo), int(st)) for lo, st in tiers)
        ok = (len(out) > 0 and all(st >= 1 and st == s0 for (_, st), (_, s0) in zip(out, tiers))
              and all(a > b for (a, _), (b, _) in zip(out, out[1:])) and out[-1][0] == 0.0
              and all(math.isfinite(lo) and lo >= 0.0 for lo, _ in out))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"beam_tiers must be ((lower power, stride ≥ 1), ...) with falling bounds ending at 0, "
                         f"got {tiers!r}")
    return out


#: The ``final`` preset's table cell for randomly oriented populations (its oriented ones: 1°):
#: costs nothing at render time (TableQuality.random_table_resolution_deg).
RANDOM_FINAL_TABLE_DEG = 0.5

QUALITY_PRESETS = {
    "preview": TableQuality("preview", 2.0, 1 << 16),
    "final": TableQuality("final", 1.0, 1 << 19, random_table_resolution_deg=RANDOM_FINAL_TABLE_DEG),
    "reference": TableQuality("reference", 0.5, 1 << 22, beam_tiers=EXACT_TIERS, supersample=REFERENCE_SUPERSAMPLE),
}


def resolve_quality(quality):
    if quality is None:
        return QUALITY_PRESETS["final"]
    if isinstance(quality, TableQuality):
        return quality
    if isinstance(quality, str):
        try:
            return QUALITY_PRESETS[quality.lower()]
        except KeyError:
            raise ValueError(f"quality must be one of {sorted(QUALITY_PRESETS)}, got {quality!r}") from None
    raise ValueError(f"quality must be a preset name or TableQuality, got {quality!r}")


def lattice_seeds(segment, dims=3):
    """The scramble seeds of lattice ``segment``: ``dims`` seeded uint32, one per coordinate.

    A render call's lattice (all its wavelengths) is the scrambled Sobol' sequence of
    :mod:`.lattice` with these seeds, ``segment`` = ``TableQuality.lattice_offset``: calls with
    different offsets are independent randomised-QMC replicates, and their difference
    measures the lattice noise. (Before, consecutive segments of one unshifted R3 sequence were
    used, and neighbouring segments' errors were correlated: on S6 a second copy of a render
    differed from the first by 1.7% while both were 3.6% from a converged map.)
    """
    return np.random.default_rng([LATTICE_SEED, int(segment)]).integers(0, 1 << 32, int(dims), dtype=np.uint32)


def r3_lattice(n, dims=3, offset=0.5, start=0):
    """Points ``start … start + n − 1`` of the R_d low-discrepancy sequence in [0, 1)^dims.

    ``x_k = frac(offset + k·α)`` (``offset`` a scalar or one per dimension: a shifted lattice) with ``α_i = g^−i`` and g the real root of ``x^(d+1) = x + 1``
    (M. Roberts 2018, "The unreasonable effectiveness of quasirandom sequences"). The cone
    integration's kernels use it; the orientation lattice is scrambled Sobol' (:mod:`.lattice`).
    """
    g = {1: 1.6180339887498948482, 2: 1.32471795724474602596, 3: 1.22074408460575947536}.get(dims)
    if g is None:
        g = 2.0
        for _ in range(60):
            g = (1.0 + g) ** (1.0 / (dims + 1))
    alpha = (1.0 / g) ** np.arange(1, dims + 1)
    x = np.arange(start, start + n, dtype=np.float64)[:, None] * alpha[None, :]
    x += offset
    x -= np.floor(x)  # frac, exactly (Sterbenz); np.mod takes 8× longer
    return x


# --- path classes -------------------------------------------------------------------------

PATH_CLASS_REFLECTION, PATH_CLASS_60, PATH_CLASS_90, PATH_CLASS_INTERNAL, PATH_CLASS_PARALLEL = range(5)
#: Class ids of the names a scene's ``path_filter`` uses (:data:`scene.PATH_CLASSES`).
PATH_CLASS_NAMES = dict(zip(PATH_CLASSES, (PATH_CLASS_REFLECTION, PATH_CLASS_60, PATH_CLASS_90, PATH_CLASS_INTERNAL)))


def beam_classes(table):
    """Path class of every beam: reflection, 60° wedge, 90° wedge, internal, parallel faces."""
    length = table.length.astype(np.int64)
    a = table.entry_face.astype(np.int64)
    b = table.exit_face.astype(np.int64)
    prism_a, prism_b = a < 6, b < 6
    cls = np.full(length.size, PATH_CLASS_INTERNAL, dtype=np.int8)
    cls[length == 1] = PATH_CLASS_REFLECTION
    two = length == 2
    diff = np.abs(a - b) % 6
    cls[two & prism_a & prism_b & ((diff == 2) | (diff == 4))] = PATH_CLASS_60
    cls[two & (prism_a != prism_b)] = PATH_CLASS_90
    cls[two & ((prism_a & prism_b & (diff == 3)) | (~prism_a & ~prism_b))] = PATH_CLASS_PARALLEL
    return cls


def _beam_mask(table, path_filter, forward_mask=None):
    """Beams that go into maps: not forward, and in the path filter (if any)."""
    keep = ~(table.forward_mask() if forward_mask is None else forward_mask)
    if path_filter:
        cls = beam_classes(table)
        allowed = np.zeros(5, dtype=bool)
        for name in path_filter:
            allowed[PATH_CLASS_NAMES[name]] = True
        keep &= allowed[cls]
    return keep


# --- the renderer ----------------------------------------------------------------------------

_DEFAULT_CACHE = None


def _default_cache():
    global _DEFAULT_CACHE
    if _DEFAULT_CACHE is None:
        _DEFAULT_CACHE = TableCache()
    return _DEFAULT_CACHE


@computes
def render_table(scene, projection, n_values, quality=None, cache=None, mix=None, threads=None):
    """Render every population of ``scene`` for each refractive index with the tables.

    Parameters
    ----------
    scene : Scene
    projection : projection object (:mod:`halo_addon.core.projection`)
    n_values : array_like, shape (L,)
        Refractive indices (one per wavelength).
    quality : str or TableQuality, optional
        ``"preview"``, ``"final"`` (default) or ``"reference"``.
    cache : TableCache, optional
        Where tables come from (default: the on-disk cache of :func:`table3d.default_cache_dir`).
    mix : array_like, shape (L, C), optional
        Return the C maps ``Σ_l mix[l, c] · map_l`` instead of the L maps (e.g. the RGB weights
        of :func:`spectrum.spectral_rgb_weights`): the solar disk is then convolved C times
        instead of L (16 wavelengths: 3.3 of S6's 14 CPU s at (2°, 2^19) went to convolutions).
    threads : int, optional
        Worker threads (default :func:`runtime.default_threads`): each wavelength's lattice
        populations and each cone map (a wavelength's, or a node's when mixed) are computed in
        parallel; a render with one such piece runs on the calling thread. The maps are the same
        to the last bit for any count.

    Returns
    -------
    MethodResult
        Maps (L, H, W) — or (C, H, W) with ``mix`` — in 1/sr with the solar disk, forward
        fractions (L,), info.
    """
    from .render import MethodResult

    q = resolve_quality(quality)
    cache = cache or _default_cache()
    sun = scene.sun
    s_world = sun_direction(sun.elevation_rad, sun.azimuth_rad)
    weights = np.array([p.weight for p in scene.populations], dtype=float)
    weights = weights / weights.sum()
    n_values = np.atleast_1d(np.asarray(n_values, dtype=float))
    forward = np.zeros(n_values.size)
    info = {"quality": q.name, "table_resolution_deg": q.table_resolution_deg, "orientations": q.orientations,
            "tables": [], "timings": {}}
    t_tables = 0.0
    is_equirect = type(projection).__name__ == "EquirectProjection"
    # Spectral scenes share one lattice budget: the lattice gets a wavelength coordinate and
    # wavelength l takes its points in bin l of L (about N / L, at least
    # MIN_ORIENTATIONS_PER_INDEX), so colour costs about what one monochrome map does, every
    # wavelength stays an unbiased quadrature, and the wavelengths' points interleave. Measured
    # on S6 (2° tables, replicate differences, standard metric, scrambled Sobol'): 2.33% at
    # 2^20 where 16 separately scrambled lattices of 2^16 gave 2.43%; one wavelength alone at
    # 2^20: 0.72% — the colour weights' lobes leave each bin's own noise in the RGB map. Mixed,
    # the bins' widths follow the wavelengths' weight in the channels (lattice_wavelength_edges):
    # S6 (cone 5 λ on 1°, plates' lattice on 0.5°; standard metric, 2026-12-24): 0.513 → 0.478 %
    # at 2^20 against the reference rebuilt with the shares (0.513 → 0.479 % against the
    # equal-split one), 0.428 → 0.410 % at 2^21 against the equal-split one.
    per_index = max(q.orientations // n_values.size, min(q.orientations, MIN_ORIENTATIONS_PER_INDEX))
    info["orientations_per_index"] = per_index
    fine = _finer_projection(projection, q.supersample) or projection
    deblur = is_equirect and splat_deblurs(scene, q, fine)
    info["splat_deblur"] = deblur
    any_oriented = any(p.orientation.kind != "random" for p in scene.populations)
    rings = None  # pixel geometry of the random profiles, shared by all wavelengths
    # keys of the tables the oriented populations take (a random one on the same table loads it)
    oriented_tables = {q.table_spec(p, n, scene.max_internal, is_equirect).key() for p in scene.populations
                       if p.orientation.kind != "random" for n in n_values}
    if mix is not None:
        mix = np.asarray(mix, dtype=float)
        if mix.ndim != 2 or mix.shape[0] != n_values.size or not np.all(np.isfinite(mix)):
            raise ValueError(f"mix must be a finite (L, C) array with L = {n_values.size} refractive indices, "
                             f"got shape {mix.shape}")
    # Mixed: the joint lattice's wavelengths take shares by their weight in the channels (else equal).
    lattice_edges = None
    if mix is not None and n_values.size > 1 and q.wavelength_share_floor < 1.0:  # (1: the equal bins)
        lattice_edges = lattice_wavelength_edges(mix, q.wavelength_share_floor)
        info["lattice_wavelength_shares"] = [float(b - a) for a, b in zip(lattice_edges[:-1], lattice_edges[1:])]
    mixed_acc = {}  # mirrored? -> C arrays of the buffer's size: Σ_l mix[l, c] · buffer_l
    layout = [None]  # a lattice buffer: the layout of mixed_acc's arrays
    # Lattice buffers mixed and cleared, for the next wavelength's task (a fresh 75 MB buffer of
    # S6's 3× grid per task is faulted in anew: 16 × 18 000 pages).
    spare_buffers = []
    # Float32 lattice buffers and channel sums for a mixed render of modest point counts
    # (LATTICE_FLOAT32_MAX_ORIENTATIONS): half the memory traffic of the splats and the mixing.
    buffer_dtype = np.float32 if q.orientations <= LATTICE_FLOAT32_MAX_ORIENTATIONS else np.float64
    mix_scratch = np.empty(MIX_BLOCK, dtype=buffer_dtype)  # one for every wavelength and buffer (the consumers run on this thread)
    maps = np.zeros((n_values.size if mix is None else mix.shape[1], projection.height, projection.width))
    bin_cache = {}  # the lattice's wavelength bins, shared by the wavelengths' calls
    mixed_polar = {}  # (polar grid shape, cone settings) -> (C, nD, nα): the cone's mixed maps
    if mix is not None:
        # The cone's wavelengths: cone_mix[g] mixes node g's polar map (zero rows: not a node).
        cone_h = cone_wavelength_weights(n_values, q.cone_wavelengths, importance=np.abs(mix).sum(axis=1))
        cone_mix = cone_h.T @ mix
        cone_forward = np.zeros((len(scene.populations), n_values.size))  # per population and node
    t_start = time.perf_counter()
    # The heavy pieces (a wavelength's lattice or cone map of a population) run on worker
    # threads; everything they add into is added on this thread, in the order of the serial
    # loop, so the maps do not depend on the thread count (OrderedTasks). A render with one
    # such piece (a monochrome map of one oriented law) runs it here: a worker's malloc arena
    # would fault its full-grid maps in anew (75 MB each on the 3× grid).
    cone_pops = [p.orientation.kind != "random" and uses_cone(p, q, is_equirect) for p in scene.populations]
    lattice_pops = sum(p.orientation.kind != "random" and not c for p, c in zip(scene.populations, cone_pops))
    n_cone = sum(cone_pops)
    if mix is None:
        pieces = n_values.size * (lattice_pops + n_cone)
    else:  # a wavelength's lattice laws are one piece; the cone runs at its nodes
        pieces = n_values.size * min(lattice_pops, 1) + n_cone * int(np.count_nonzero(cone_h.any(axis=0)))
    def oriented_table(pop, n):
        """The table of an oriented population at index ``n``, loaded (or baked) and noted."""
        nonlocal t_tables
        t0 = time.perf_counter()
        spec = q.table_spec(pop, n, scene.max_internal, is_equirect)
        table, hit = cache.get(spec)
        t_tables += time.perf_counter() - t0
        info["tables"].append({"key": spec.key(), "cached": bool(hit), "bake_seconds": table.bake_seconds})
        _warn_narrow_tilt(pop, spec.resolution_deg, info)
        return table

    def random_profile(pop, n):
        """A random population's radial profile at index ``n``: (deviation edges, mass, forward)."""
        nonlocal t_tables
        t0 = time.perf_counter()
        # Only the table's radial profile is needed: cached apart, the table not kept — unless
        # an oriented population of this render takes the same table (then it is loaded, or
        # baked and saved, once, and the profile comes from it).
        spec = q.table_spec(pop, n, scene.max_internal)
        if spec.key() in oriented_tables:
            cache.get(spec)
        profile, hit = random_profile_cached(cache, spec, scene.path_filter)
        t_tables += time.perf_counter() - t0
        info["tables"].append({"key": spec.key(), "cached": bool(hit), "derived": "random_profile"})
        return profile

    def mix_polar(result, li, pi, w):
        """A cone node's polar map, mixed into the C channels' polar maps (on this thread)."""
        polar, fwd, q_splat = result
        slot = mixed_polar.get((polar.shape, q_splat))
        if slot is None:
            slot = mixed_polar[polar.shape, q_splat] = np.zeros((mix.shape[1],) + polar.shape)
        for c in range(mix.shape[1]):
            slot[c] += (w * cone_mix[li, c]) * polar
        cone_forward[pi, li] = fwd  # interpolated like its map, after the loop

    cone_buffers = []  # mixed: per polar grid, the C channels' splat buffers of the cone's maps

    def submit_cone_splat(tasks):
        """Every cone node mixed: their fine-grid splat (one per polar grid, the C channels at
        once) as a piece of work of its own, beside the lattice's wavelengths still running."""
        from .render_cone import polar_to_buffers

        grids = list(mixed_polar.items())
        mixed_polar.clear()
        # allocated on this thread (a worker's malloc arena would map and fault them in anew)
        # float32: a polar bin is about a fine pixel, so a pixel sums a few splats (LATTICE_FLOAT32_MAX_ORIENTATIONS)
        buffers = [[_SplatBuffer(fine, np.float32) for _ in range(mix.shape[1])] for _ in grids]

        def work():
            return [polar_to_buffers(polar, s_world, fine, q_splat, buffers=b)
                    for ((_, q_splat), polar), b in zip(grids, buffers)]

        tasks.submit(work, cone_buffers.extend, stream="cone splat")

    with OrderedTasks(1 if pieces < 2 else threads) as tasks:
        if mix is not None and any(p.orientation.kind == "random" for p in scene.populations):
            # Random populations, mixed: the pixel means are linear in the profile, so the
            # wavelengths' profiles are mixed here and C of them projected, not L (S6, 16 λ:
            # 0.9 → 0.2 CPU s), on a worker beside the first oriented pieces (after the loop it
            # ran alone on this thread once the workers were done: ~0.2 s of S6's tail).
            mixed_profile = None  # (deviation edges, (C, K) Σ_l mix[l, c] · w · random profile mass)
            for li, n in enumerate(n_values):
                for pop, w in zip(scene.populations, weights):
                    if pop.orientation.kind == "random":
                        edges, mass, fwd = random_profile(pop, n)
                        if mixed_profile is None:
                            mixed_profile = (edges, np.zeros((mix.shape[1], mass.size)))
                        elif not np.array_equal(edges, mixed_profile[0]):
                            raise AssertionError("random profiles of one render share their deviation bins")
                        mixed_profile[1][:] += (w * mix[li])[:, None] * mass[None, :]
                        forward[li] += w * fwd

            def project_random(edges=mixed_profile[0], masses=mixed_profile[1]):
                rings = _PixelRings(projection, s_world, PROFILE_STEP_RAD)
                # unclipped: colour weights can make a channel's mix negative
                return [profile_to_projection(edges, m, s_world, sun.disk_diameter_rad, projection, rings, clip=False)
                        for m in masses]

            def add_random(images):
                for c, image in enumerate(images):
                    maps[c] += image

            tasks.submit(project_random, add_random, stream="random")
        splat_pending = mix is not None and n_cone > 0
        if splat_pending:
            from .render_cone import cone_polar

            # The cone's nodes first (S6: ~1.3 CPU-s each, the longest pieces), so that their
            # fine-grid splat runs beside the lattice's last wavelengths instead of alone after
            # them (S6 at 2^20: ~1 s of a single thread). Each stream keeps its pieces' order,
            # so the maps are those of the serial loop to the last bit.
            for li, n in enumerate(n_values):
                for pi, (pop, w) in enumerate(zip(scene.populations, weights)):
                    if cone_pops[pi] and cone_h[:, li].any():
                        table = oriented_table(pop, n)
                        info.setdefault("integrators", []).append("cone")
                        tasks.submit(functools.partial(cone_polar, table, pop, s_world, sun.disk_diameter_rad,
                                                       scene.path_filter, q.cone()),
                                     functools.partial(mix_polar, li=li, pi=pi, w=w), stream="cone")
        for li, n in enumerate(n_values):
            if splat_pending and tasks.poll("cone") == 0:
                submit_cone_splat(tasks)
                splat_pending = False
            # This index's random populations (mixed renders mix their profiles instead).
            acc = np.zeros((projection.height, projection.width)) if mix is None else None
            # The fine-grid map of this index's lattice (and unmixed cone) populations, allocated
            # by the first one: a spectral render whose oriented laws all go through the cone's
            # mixed polar maps or the lattice's mixed buffers has none.
            oriented = [None]
            lattice_jobs = []  # mixed: this wavelength's lattice populations, splatted in one task
            for pi, (pop, w) in enumerate(zip(scene.populations, weights)):
                cone = cone_pops[pi]
                if cone and mix is not None and not cone_h[:, li].any():
                    if q.integrator == "cone":
                        info.setdefault("integrators", []).append("cone (interpolated)")
                    continue  # this wavelength's cone map comes from its neighbouring nodes
                if pop.orientation.kind == "random":
                    if mix is None:
                        edges, mass, fwd = random_profile(pop, n)
                        if rings is None:
                            rings = _PixelRings(projection, s_world, PROFILE_STEP_RAD)
                        acc += w * profile_to_projection(edges, mass, s_world, sun.disk_diameter_rad, projection,
                                                         rings)
                        tasks.submit(_nothing, functools.partial(_add_known, forward, li, w * fwd))
                    continue  # mixed: done before this loop
                if cone and mix is not None:
                    continue  # a node: submitted above, mixed on the polar grid, splatted once per channel
                table = oriented_table(pop, n)
                if q.integrator == "cone" and pop.orientation.kind != "random":
                    info.setdefault("integrators", []).append("cone" if cone else "lattice")
                if cone:
                    from .render_cone import render_cone

                    work = functools.partial(render_cone, table, pop, s_world, sun.disk_diameter_rad, fine,
                                             scene.path_filter, q.cone())
                    tasks.submit(work, functools.partial(_add_oriented, oriented, forward, li, w))
                    continue
                joint = (li, n_values.size) if n_values.size > 1 else None
                lattice = functools.partial(
                    _render_oriented, table, pop, s_world, sun.disk_diameter_rad, fine, scene.path_filter,
                    per_index * n_values.size, disk_in_samples=not is_equirect, lattice_segment=q.lattice_offset,
                    beam_tiers=q.tiers, wavelength_bin=joint, exit_model=q.exit_model, bin_cache=bin_cache,
                    wavelength_edges=lattice_edges)
                if mix is None:
                    tasks.submit(lattice, functools.partial(_add_oriented, oriented, forward, li, w))
                    continue
                # Mixed: the wavelength's lattice populations splat into one buffer (two when
                # some laws are mirrored at the end and some not; times w, normalised) in one
                # task, mixed into C accumulators in the buffer's own layout: mass, density and
                # mirror image are taken once per channel at the end instead of once per
                # population and wavelength (S6, 16 λ: 32 full-map passes of each on the 3× grid).
                lattice_jobs.append((lattice, w, _population_mirror_columns(pop, fine, s_world) is not None))
            if lattice_jobs:
                # The buffers are taken here: new ones allocated on this thread (a worker's
                # malloc arena would map the 75 MB of S6's 3× grid afresh, fault it in every time).
                buffers = {}
                for _, _, mirrored in lattice_jobs:
                    if mirrored not in buffers:
                        buffers[mirrored] = spare_buffers.pop() if spare_buffers else _SplatBuffer(fine, buffer_dtype)

                def splat(jobs=tuple(lattice_jobs), buffers=buffers):
                    return [w * lattice(into=buffers[mirrored], scale=w)[1] for lattice, w, mirrored in jobs]

                def mix_buffers(fwds, li=li, buffers=buffers):
                    for mirrored, buf in buffers.items():
                        total = mixed_acc.get(mirrored)
                        if total is None and buf.hi > buf.lo:
                            total = mixed_acc[mirrored] = [np.zeros(buf.acc.size, dtype=buf.acc.dtype) for _ in range(mix.shape[1])]
                            layout[0] = buf
                        buf.drain_into(total, mix[li], mix_scratch)  # (S6: 16 λ × 3 channels over ~40 MB)
                        spare_buffers.append(buf)  # (layout[0] keeps only its layout in use)
                    for f in fwds:
                        forward[li] += f

                tasks.submit(splat, mix_buffers)
            if mix is None:
                def finish(_, li=li, acc=acc, oriented=oriented):
                    maps[li] = acc + _finish_oriented(oriented[0], sun, is_equirect, fine, projection, deblur)

                tasks.submit(_nothing, finish)
        if splat_pending:  # the cone's nodes ended after the loop: their splat now
            tasks.drain(("cone",))
            submit_cone_splat(tasks)
        tasks.drain()
        if mix is not None:
            forward += (weights[:, None] * (cone_forward @ cone_h.T)).sum(axis=0)
        if mix is not None and any_oriented:
            # Channel by channel, each accumulator dropped once read.
            columns = _equirect_mirror_columns(fine, s_world)

            # On this thread, channel by channel: a channel's full-grid maps (75 MB each on S6's
            # 3× grid) are above what a worker thread's malloc arena can hold (64 MB heaps), so a
            # worker maps and faults them in anew every time (S6, 2 threads: 330 000 page faults,
            # 1.2 s). The densities' sum goes by blocks of rows on both threads (_sum_densities),
            # the solar disk too (maps.convolve_solar_disk).
            for c in range(mix.shape[1]):
                parts = [(layout[0], total[c], mirrored) for mirrored, total in mixed_acc.items()]
                parts += [(buffers[c], buffers[c].acc, False) for buffers in cone_buffers]
                for total in mixed_acc.values():
                    total[c] = None
                for buffers in cone_buffers:
                    buffers[c] = None
                oriented = _sum_densities(parts, columns, threads) if parts else None
                del parts
                maps[c] += _finish_oriented(oriented, sun, is_equirect, fine, projection, deblur, density=False)
                del oriented
    t_render = time.perf_counter() - t_start - t_tables
    info["timings"] = {"tables_seconds": t_tables, "render_seconds": t_render}
    return MethodResult(maps=maps.astype(np.float32), forward_fraction=forward, info=info, mixed=mix is not None)


#: Most lattice points (all wavelengths) at which a mixed render splats its wavelengths' lattice
#: buffers, and sums their colour channels, in float32 (else float64). A pixel's sum of c splats
#: is then off by at most c·2⁻²⁴ of itself: S6's plates at 2^20 points put at most a few hundred
#: splats of one wavelength in a pixel (≤ 3e-5), and the map moved by 2.3e-7 (largest pixel
#: difference over the largest pixel) for 0.95× the CPU of a plates-only 16-λ render and, with
#: the cone's channel buffers in float32 too, 0.80× the wall time of a whole S6 render (eight
#: alternating rounds each, two threads, 2026-12-25: the splats, the mixing and the channels'
#: densities stream half the bytes). The references (S6: 2^25 points) stay in float64.
LATTICE_FLOAT32_MAX_ORIENTATIONS = 1 << 22


def _nothing():
    """Work of a task that only orders its consumer (:class:`runtime.OrderedTasks`)."""
    return None


def _add_known(target, index, value, _result):
    """``target[index] += value``, known before the task (ordered by a :func:`_nothing` task)."""
    target[index] += value


def _add_oriented(oriented, forward, li, w, result):
    """Consume an oriented map ``(m, fwd)``: ``oriented[0] += w·m`` (allocated by the first), the
    forward fraction into ``forward[li]``."""
    m, fwd = result
    oriented[0] = w * m if oriented[0] is None else np.add(oriented[0], w * m, out=oriented[0])
    forward[li] += w * fwd


def lattice_wavelength_edges(mix, floor=WAVELENGTH_SHARE_FLOOR):
    """Edges (L + 1,) in [0, 1] of a mixed spectral render's wavelength bins on its joint
    lattice: bin l's width is the share of :data:`WAVELENGTH_SHARE_FLOOR`'s rule, rounded to
    dyadic edges. ``mix`` (L, C): the render's channel weights (all zero: equal bins)."""
    mix = np.asarray(mix, dtype=float)
    if mix.ndim != 2 or mix.shape[0] < 1 or not np.all(np.isfinite(mix)):
        raise ValueError(f"mix must be a finite (L, C) array, got shape {mix.shape}")
    if not 0.0 < floor <= 1.0:
        raise ValueError(f"floor must be in (0, 1], got {floor!r}")
    n_bins = mix.shape[0]
    norm = np.sqrt(np.sum(mix * mix, axis=1))
    total = float(norm.sum())
    share = np.full(n_bins, 1.0 / n_bins) if not total > 0.0 else floor / n_bins + (1.0 - floor) * norm / total
    units = 1 << max(WAVELENGTH_EDGE_BITS, int(math.ceil(math.log2(n_bins))) + 4)
    cum = np.rint(np.cumsum(share) * units).astype(np.int64)
    cum[-1] = units
    edges = np.concatenate([[0], cum])
    if np.any(np.diff(edges) < 1):  # not with the floor's ≥ 4 units per bin; kept as a guard
        edges = np.rint(np.arange(n_bins + 1) * (units / n_bins)).astype(np.int64)
    return tuple(float(e) / units for e in edges)


def _wavelength_bins(cache, start, m, dims, seeds, n_bins, edges=None):
    """``(bins, digits)`` of lattice points start … start + m − 1: each point's wavelength bin
    (int16; of ``n_bins`` equal ones, or between ``edges``, :func:`lattice_wavelength_edges`)
    and its other coordinates' unscrambled digits ((m, dims − 1) uint32), kept in
    ``cache`` (a dict or None) for the other wavelengths of the render. Each would otherwise
    draw the whole run's wavelength coordinate again (S6 at 2^21: 16 × 2^21 coordinates, ~1 CPU
    s), and its own points' digits one bit plane at a time (0.9 CPU s at 2^21) where the run's
    come from one accumulated XOR per coordinate."""
    key = (start, m, dims, tuple(seeds), n_bins, edges)
    if cache is not None and key in cache:
        return cache[key]
    digits = sobol_digits(start, m, dims)
    lam = scramble_digits(digits[:, dims - 1:], seeds, [dims - 1])[:, 0]
    if edges is None:
        bins = np.minimum(np.floor(lam * n_bins), n_bins - 1).astype(np.int16)
    else:
        if len(edges) != n_bins + 1:
            raise ValueError(f"{n_bins} wavelength bins need {n_bins + 1} edges, got {len(edges)}")
        bins = np.searchsorted(np.asarray(edges[1:-1]), lam, side="right").astype(np.int16)
    out = (bins, np.ascontiguousarray(digits[:, :dims - 1]))
    if cache is not None:
        cache[key] = out
    return out


def splat_deblurs(scene, quality, fine):
    """Whether an equirect render of ``scene`` at ``quality`` on the fine grid ``fine`` takes its
    splats' blur out (TableQuality.splat_deblur): with the solar disk (the taps go with its
    convolution), and only when every oriented law spreads its crystals by
    at least a fine pixel (π / height) — a tilt σ, or the σ of each normal axis law. A narrower
    law (σ = 0, a fixed axis) draws point- or line-like features, not a density smooth at the
    pixel scale, and the second-order taps ring beside them (σ = 0 plates, 0.5° map on its 3×
    grid: −0.6 % of the subsun's peak next to it)."""
    if not quality.splat_deblur or not scene.sun.disk_diameter_rad > 0.0:
        return False
    pixel_rad = math.pi / fine.height
    for pop in scene.populations:
        o = pop.orientation
        if o.kind == "random":
            continue
        widths = [a.sigma_rad for a in o.axes if a.dist == "normal"] if o.kind == "axes" else [o.tilt_sigma_rad]
        if any(w < pixel_rad for w in widths):
            return False
    return True


def _finish_oriented(oriented, sun, is_equirect, fine, projection, deblur=False, density=True):
    """An oriented map on the fine grid → the caller's pixels: solar disk (equirect; with
    ``deblur``, the splats' blur taken out in the same pass: TableQuality.splat_deblur), binning.

    ``density``: the map is one wavelength's phase function, so the deblurred map's dips below
    zero beside sharp edges (≤ 1.5e-4 of its peak at 1440 × 720, 6e-4 at 720 × 360 with the sun
    at the zenith; :func:`splat_deblurs`) are cut off: light is
    never negative. A mixed render's colour channels (signed weights) keep their values."""
    if oriented is None:
        return 0.0
    k = fine.width // projection.width
    if is_equirect and sun.disk_diameter_rad > 0.0 and oriented.any():
        from .maps import SPLAT_BLUR_PX2, convolve_solar_disk

        # linear: once per map; binned in the same pass (no convolved map on the fine grid)
        out = convolve_solar_disk(oriented, sun.disk_diameter_rad, bin_factor=k,
                                  splat_blur_px2=SPLAT_BLUR_PX2 if deblur else 0.0)
        return np.maximum(out, 0.0, out=out) if deblur and density else out
    if fine is not projection:
        oriented = _bin_to(oriented, fine, projection, k)
    return oriented


def uses_cone(population, quality, is_equirect=True):
    """Whether ``population`` is integrated by :mod:`render_cone` at ``quality``: the cone is
    chosen, its ``cone_kinds`` take the law, and it covers the law on this projection (else the
    lattice runs, :data:`INTEGRATORS`)."""
    if quality.integrator != "cone":
        return False
    from .render_cone import cone_supported

    kinds = quality.cone_kinds
    if kinds is not None and population.orientation.kind not in kinds:
        return False
    return bool(is_equirect and cone_supported(population.orientation))


#: Measured (stability suite): plates with σ = 0.01° and σ = 0 differ by 4.9% (coarse L1) when
#: the sun's incidence falls mid-cell of a 2° table; first order, so about 2.5% per degree of cell.
NARROW_TILT_ERROR_PER_DEG = 0.025


def _warn_narrow_tilt(population, cell, info):
    """Warn when a tilt σ is far below the table cell (degrees; the cell model is first order across it)."""
    o = population.orientation
    sigma_deg = math.degrees(o.tilt_sigma_rad)
    if o.kind in ("plate", "column", "parry", "lowitz") and 0.0 < sigma_deg < 0.5 * cell:
        message = (f"tilt sigma {sigma_deg:.3g} deg is below half the table cell ({cell:g} deg): "
                   f"resolution too coarse for this sigma; the map can be off by up to about "
                   f"{100 * NARROW_TILT_ERROR_PER_DEG * cell:.1f}% (relative L1) where the sun's incidence "
                   f"falls mid-cell; use a finer quality")
        warnings = info.setdefault("warnings", [])
        if message not in warnings:
            warnings.append(message)


def _cell_weights(table):
    """Cross-section × solid angle of every table cell, normalised to sum to 1 (random law)."""
    t_lo, t_hi, p_lo, p_hi = table.cell_bounds()
    w = (np.cos(t_lo) - np.cos(t_hi)) * (p_hi - p_lo) * table.cross_section
    return w / w.sum()


def random_profile(table, path_filter=None, step_rad=PROFILE_STEP_RAD):
    """Deviation profile of randomly oriented crystals from a table (computed once per table,
    path filter and step, and kept with the table: it depends on nothing else).

    Returns
    -------
    edges_rad : ndarray, shape (K + 1,)
        Deviation bin edges over [0, π].
    mass : ndarray, shape (K,)
        Fraction of the intercepted light scattered into each deviation bin (forward beam
        excluded); ``p = mass / (2π (cos D₀ − cos D₁))`` in 1/sr.
    forward : float
        Forward-beam fraction.
    """
    key = ("random_profile", None if path_filter is None else tuple(path_filter), float(step_rad))
    return table.cached(key, lambda: _random_profile(table, path_filter, step_rad))


#: Version of :func:`_random_profile`'s result, part of its on-disk cache key: bump it when a
#: change moves the profile a table gives.
RANDOM_PROFILE_VERSION = 1


def random_profile_cached(cache, spec, path_filter=None, step_rad=PROFILE_STEP_RAD):
    """:func:`random_profile` of the table of ``spec`` through ``cache``'s derived-data layer
    (:meth:`table3d.TableCache.derived`): ``((edges, mass, forward), hit)``. A render of randomly
    oriented crystals needs nothing else of their table, so the table is neither loaded nor
    kept once its profile is on disk (a few kB against 12 MB for a 1° table, 46 MB at 0.5°)."""
    params = {"path_filter": None if path_filter is None else list(path_filter), "step_rad": float(step_rad),
              "version": RANDOM_PROFILE_VERSION}
    (edges, mass, forward), hit = cache.derived(spec, "random_profile", params,
                                                lambda table: random_profile(table, path_filter, step_rad))
    return (edges, mass, float(forward)), hit


def _random_profile(table, path_filter, step_rad):
    cell_w = _cell_weights(table)
    node_all = table.node
    s = table.node_directions()
    e_all = table.direction.astype(np.float64)
    sb_all = s[node_all]
    es = np.einsum("bk,bk->b", sb_all, e_all)
    # Forward beams from the dot products already at hand (table3d.forward_from_dots).
    fwd_mask = forward_from_dots(np.einsum("bk,bk->b", e_all, e_all), es)
    forward = float(np.sum(cell_w[node_all[fwd_mask]] * table.power[fwd_mask]))
    keep = np.nonzero(_beam_mask(table, path_filter, fwd_mask))[0]
    nk = node_all[keep]
    from .beams import angle_tangents

    # Per node: tangents, cell extent h and the offset of the cell's centre from the node
    # (cells are cut in half at the domain's edges); gathered per beam below.
    tan = angle_tangents(s)  # (N, 2, 3)
    t_lo, t_hi, p_lo, p_hi = table.cell_bounds()
    node_t = np.repeat(table.theta_rad, table.phi_rad.size)
    node_p = np.tile(table.phi_rad, table.theta_rad.size)
    h_node = np.stack([t_hi - t_lo, p_hi - p_lo], axis=1)
    off_node = np.stack([0.5 * (t_lo + t_hi) - node_t, 0.5 * (p_lo + p_hi) - node_p], axis=1)

    e = e_all[keep]
    sb = sb_all[keep]
    cos_d = np.clip(-es[keep], -1.0, 1.0)
    dev = np.arccos(cos_d)
    inv_sin_d = 1.0 / np.sqrt(np.maximum(1.0 - cos_d * cos_d, 1e-30))
    # dD = -d(cos D)/sin D with d(cos D) = -(ds·e + s·de), per angle q = θ, φ.
    grad_d = np.empty((keep.size, 2))
    for q in range(2):
        jq = table.jacobian[keep, q].astype(np.float64)
        grad_d[:, q] = (np.einsum("bk,bk->b", tan[nk, q], e) + np.einsum("bk,bk->b", sb, jq)) * inv_sin_d
    pw = table.power[keep].astype(np.float64)
    weight = cell_w[nk] * pw
    pg = table.power_grad[keep].astype(np.float64)
    h = h_node[nk]
    off = off_node[nk]
    gh = grad_d * h  # deviation change across the cell, per side
    # Power-weighted centre of the cell's deviation distribution (first-order power gradient).
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(pw > 0, np.einsum("bq,bq->b", gh * pg, h) / (12.0 * pw), 0.0)
    shift += np.einsum("bq,bq->b", grad_d, off)
    # Near a TIR edge the exit direction moves infinitely fast (and the power tends to 0):
    # no cell can spread its light wider than MAX_CELL_SPREAD_RAD.
    w12 = np.minimum(np.abs(gh), MAX_CELL_SPREAD_RAD)
    w1, w2 = w12[:, 0], w12[:, 1]
    # The power-weighted centre cannot leave the cell's own deviation range.
    half_spread = 0.5 * (w1 + w2)
    centre = dev + np.clip(shift, -half_spread, half_spread)
    k = int(math.ceil(math.pi / step_rad))
    edges = np.linspace(0.0, math.pi, k + 1)
    mass = splat_trapezoids(centre, w1, w2, weight, edges)
    return edges, mass, forward


def splat_trapezoids(centre, width_a, width_b, weight, edges):
    """Bin masses of trapezoidal distributions (the sum of two uniform ones) on a uniform grid.

    Each distribution is ``U(−a/2, a/2) + U(−b/2, b/2)`` shifted to ``centre`` and carrying
    ``weight``; its second derivative is four impulses, splatted linearly onto the grid and
    integrated twice (cumulative sums): exact for the piecewise-linear density up to the
    grid's own tent filter. Widths below one step are raised to one step. Mass falling
    outside the grid is folded back onto the end bins (deviations live in [0, π]).
    """
    h = edges[1] - edges[0]
    k = edges.size - 1
    inv = 1.0 / h
    # Half-widths in steps; widths below one step are raised to one step.
    ha = np.maximum(width_a, h) * (0.5 * inv)
    hb = np.maximum(width_b, h) * (0.5 * inv)
    amp = weight * 0.25 / (ha * hb)  # weight / (a b) with a, b in steps
    # Impulses at continuous positions x (in steps; x = 0 is the centre of bin 0) on a grid
    # padded wide enough that no impulse is clipped, so the double integral returns to zero.
    x0 = (centre - edges[0]) * inv - 0.5
    reach = ha + hb
    if x0.size:
        lo = float(np.min(x0 - reach))
        hi = float(np.max(x0 + reach))
    else:
        lo, hi = 0.0, 0.0
    pad = int(max(0.0, -math.floor(lo))) + 2
    size = max(k, int(math.ceil(hi)) + 1) + pad + 3
    x0 += pad
    d2 = np.zeros(size)
    # The four corners of each trapezoid's second derivative: +amp, −amp, −amp, +amp.
    for corner, sign in ((-reach, 1.0), (hb - ha, -1.0), (ha - hb, -1.0), (reach, 1.0)):
        x = x0 + corner
        i0 = x.astype(np.int64)  # x > 0 after padding: truncation is floor
        f = x - i0
        wf = amp * f
        if sign > 0:
            d2 += np.bincount(i0, weights=amp - wf, minlength=size)[:size]
            d2 += np.bincount(i0 + 1, weights=wf, minlength=size)[:size]
        else:
            d2 -= np.bincount(i0, weights=amp - wf, minlength=size)[:size]
            d2 -= np.bincount(i0 + 1, weights=wf, minlength=size)[:size]
    slope = np.cumsum(d2)  # slope on (x_m, x_m+1)
    mass = np.cumsum(slope) - slope  # density at x_i = h Σ_{m<i} slope_m (amp in step units)
    out = mass[pad:pad + k].copy()
    # Fold what the linear model puts below 0 or above π back into the range (mirror images).
    below = mass[:pad][::-1]
    out[:below.size] += below[:k]
    above = mass[pad + k:]
    out[k - min(above.size, k):] += above[:k][::-1]
    return np.maximum(out, 0.0)


def _disk_chord_kernel(radius_rad, step_rad):
    """Radial profile of a uniform disk across a line: ∝ sqrt(r² − x²), normalised to sum 1."""
    m = int(math.ceil(radius_rad / step_rad))
    x = np.arange(-m, m + 1) * step_rad
    # Average the chord length over each step for accuracy at small radii.
    sub = np.linspace(-0.5, 0.5, 9)[None, :] * step_rad + x[:, None]
    k = np.sqrt(np.clip(radius_rad**2 - sub**2, 0.0, None)).mean(axis=1)
    return k / k.sum()


class _PixelRings:
    """Per-pixel geometry of a radial profile's pixel means (one projection, sun and step).

    Over a pixel the deviation is close to linear in the pixel coordinates, so its
    distribution there is the trapezoid U(a) ⊗ U(b) of the deviation changes a, b across the
    pixel's columns and rows: the four corners of that trapezoid and the exact trapezoid
    average of sin D (the ring weight) depend on the view alone, so a spectral render
    computes them once for all its wavelengths. Equirect maps keep half their columns
    (mirror symmetry about the sun's vertical).
    """

    def __init__(self, projection, s_world, step_rad):
        self.projection = projection
        self.step = step_rad
        self.mirror = _equirect_mirror_columns(projection, s_world)
        self.columns = _mirror_half_columns(self.mirror) if self.mirror is not None else None
        centre, across_cols, across_rows, omega = _pixel_deviation_steps(projection, s_world, self.columns)
        a = np.maximum(across_cols, step_rad)
        b = np.maximum(across_rows, step_rad)
        self.corners = (centre + 0.5 * (a + b), centre + 0.5 * (a - b), centre - 0.5 * (a - b), centre - 0.5 * (a + b))
        self.visible = omega > 0.0
        self.weight = self.trapezoid(_second_sin)

    def trapezoid(self, f):
        x1, x2, x3, x4 = self.corners
        return f(x1) - f(x2) - f(x3) + f(x4)

    def expand(self, val):
        if self.columns is None:
            return val
        out = np.empty((self.projection.height, self.projection.width))
        out[:, self.columns] = val
        out[:, self.mirror[self.columns]] = val
        return out


def _second_sin(x):
    """Second antiderivative of sin D, continued linearly beyond [0, π]."""
    x_c = np.clip(x, 0.0, math.pi)
    return (x_c - np.sin(x_c)) + (x - x_c) * (1.0 - np.cos(x_c))


def profile_to_projection(edges, mass, s_world, disk_diameter_rad, projection, rings=None, clip=True):
    """Pixel means of a radial phase-function profile around the sun.

    The profile (1/sr) is convolved with the solar disk across the radial direction (accurate
    where the deviation is large against the disk radius), then each pixel takes its average
    over the deviations it spans (:func:`_pixel_deviation_steps`): T[p sin D] / T[sin D] over
    the pixel's trapezoid of deviations, each taken exactly from second antiderivatives
    (second differences at the trapezoid's four corners, :class:`_PixelRings`).

    Linear in ``mass``; ``clip`` sets the rounding's negative values of a (non-negative)
    profile to 0 — off for a colour mix of profiles, whose channels may be negative.
    """
    band = 2.0 * math.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    p = mass / band
    step = edges[1] - edges[0]
    if disk_diameter_rad > 0.0:
        # Convolve the ring density p·sin D, so a thin ring keeps its power.
        kern = _disk_chord_kernel(0.5 * disk_diameter_rad, step)
        ring = np.convolve(mass, kern, mode="same")
        p = ring / band
    sin_c = np.sin(0.5 * (edges[:-1] + edges[1:]))
    c1 = np.concatenate([[0.0], np.cumsum(p * sin_c * step)])  # ∫ p sin D dD at the edges
    c2 = np.concatenate([[0.0], np.cumsum(0.5 * (c1[:-1] + c1[1:]) * step)])
    if rings is None or rings.projection is not projection or not math.isclose(rings.step, step, rel_tol=1e-12):
        rings = _PixelRings(projection, s_world, step)
    inv_step = 1.0 / step
    last = edges.size - 2

    def second(x):
        # Beyond [0, π] the weighted density is 0: continue linearly with the end slope.
        # The edges are uniform: linear interpolation by index, not by search.
        x_c = np.clip(x, 0.0, math.pi)
        t = x_c * inv_step
        i = np.minimum(t.astype(np.int64), last)
        f = t - i
        c1_x = c1[i] + f * (c1[i + 1] - c1[i])
        return c2[i] + f * (c2[i + 1] - c2[i]) + (x - x_c) * c1_x

    with np.errstate(invalid="ignore", divide="ignore"):
        val = np.where(rings.weight > 0.0, rings.trapezoid(second) / rings.weight, 0.0)
    val = np.where(rings.visible, np.maximum(val, 0.0) if clip else val, 0.0)
    return rings.expand(val)


def _mirror_half_columns(mirror):
    """Columns that, with their mirror images, cover every column once or twice (sorted)."""
    j = np.arange(mirror.size)
    return np.nonzero(j <= mirror)[0]


def _pixel_deviation_steps(projection, s_world, columns=None):
    """Angle from the sun at each pixel centre, its change across the pixel's columns and rows,
    and the pixel solid angles; equirect maps may ask for some ``columns`` only (their mirror
    half, :class:`_PixelRings`).

    From the pixel's corners: ``|mean(right) − mean(left)|`` and ``|mean(bottom) − mean(top)|``.
    """
    omega = projection.solid_angles()
    if type(projection).__name__ == "EquirectProjection":
        return _equirect_deviation_steps(projection, s_world, columns, omega)
    if columns is not None:
        raise ValueError("a column subset is only defined for equirect maps")
    xc = np.arange(projection.width + 1, dtype=float)
    yc = np.arange(projection.height + 1, dtype=float)
    corners, _ = projection.pixel_to_direction(xc[None, :], yc[:, None])
    dc = np.arccos(np.clip(corners @ s_world, -1.0, 1.0))
    left, right = dc[:, :-1], dc[:, 1:]
    centre = np.arccos(np.clip(projection.pixel_directions() @ s_world, -1.0, 1.0))
    across_cols = np.abs(0.5 * (right[:-1] + right[1:]) - 0.5 * (left[:-1] + left[1:]))
    across_rows = np.abs(0.5 * (left[1:] + right[1:]) - 0.5 * (left[:-1] + right[:-1]))
    return centre, across_cols, across_rows, omega


def _equirect_deviation_steps(projection, s_world, columns, omega):
    """:func:`_pixel_deviation_steps` for equirect maps, from separable row and column terms."""
    H, W = projection.height, projection.width
    cols = np.arange(W, dtype=float) if columns is None else np.asarray(columns, dtype=float)
    s = np.asarray(s_world, dtype=float)

    def cos_dev(x, y):
        # Direction at pixel coordinates (x, y): lon = π − 2πx/W, polar = πy/H.
        lon = np.pi - x * (2.0 * np.pi / W)
        polar = np.clip(y, 0.0, H) * (np.pi / H)
        horiz = np.cos(lon) * s[0] + np.sin(lon) * s[1]
        return np.clip(np.sin(polar)[:, None] * horiz[None, :] + (np.cos(polar) * s[2])[:, None], -1.0, 1.0)

    yc = np.arange(H + 1, dtype=float)
    left = np.arccos(cos_dev(cols, yc))
    right = np.arccos(cos_dev(cols + 1.0, yc))
    centre = np.arccos(cos_dev(cols + 0.5, yc[:-1] + 0.5))
    across_cols = np.abs(0.5 * (right[:-1] + right[1:]) - 0.5 * (left[:-1] + left[1:]))
    across_rows = np.abs(0.5 * (left[1:] + right[1:]) - 0.5 * (left[:-1] + right[:-1]))
    if columns is not None:
        omega = omega[:, columns]
    return centre, across_cols, across_rows, omega


#: Beam samples (orientation, beam) per gather-and-splat batch: bounds the temporaries (about
#: 250 bytes a sample: the two (15, S) float32 gathers, pixel coordinates, the bilinear
#: splat's four indices and weights) at ~110 MB whatever the tiers (every beam at every
#: orientation gives 4–5 M samples a chunk). ``np.add.at`` has no per-call cost to amortise.
SAMPLE_BATCH = 1 << 19

#: Rows of the packed beam columns (:func:`_tiers`). Both layouts start with the power and its
#: θ and φ derivatives (times the tier's stride). First-order layout (``"linear"``, 12 rows):
#: then the exit direction and its θ and φ derivatives.
_P, _GT, _GP, _E, _JT, _JP = 0, 1, 2, slice(3, 6), slice(6, 9), slice(9, 12)
#: Exact layout (``"exact"``, 15 rows, :mod:`.exit_geometry`): then the D6h element's nonzero
#: entries (xx, xy, yx, yy, zz), ``g n_e``, the exit normal, and 1 for refracted beams. An
#: external reflection stores ``−g`` and zeros for ``g n_e`` and ``n_x``: the refraction's
#: expressions then reduce to ``e = g s`` (:func:`_exact_exits`).
_G, _GNE, _NX, _REFRACTED = slice(3, 8), slice(8, 11), slice(11, 14), 14
#: Rows of the packed orientation columns: the 3×3 domain-crystal → world matrix (row-major),
#: the cell offsets (θ − θ_i, φ − φ_j), the cross-section and the domain direction towards the sun.
_MAT, _DT, _DP, _AREA, _SD = slice(0, 9), 9, 10, 11, slice(12, 15)
_ORIENT_ROWS = 15


@dataclass
class _Tier:
    stride: int
    start: np.ndarray  # (nodes + 1,) CSR offsets of the tier's beams into the packed columns
    count: np.ndarray  # (nodes,)


def _tiers(table, keep, beam_tiers=BEAM_TIERS, layout="linear"):
    """The tiers' beams packed as columns of one (R, B) float32 array, tier by tier, by node:
    ``(tiers, columns, keys)``.

    Rows :data:`_P`, :data:`_GT`, :data:`_GP`: power and derivatives, times the tier's stride, so
    a sample's weight is ``max(p + g_θ δθ + g_φ δφ, 0) × area``. ``layout="linear"``: then
    :data:`_E`, :data:`_JT`, :data:`_JP` (direction and its derivatives); R = 12, ``keys`` None.
    ``layout="exact"``: R = 3, and ``keys`` (B,) int16 the beams' columns of the exit geometry's
    lookup (:func:`_exact_keys`; rows :data:`_G` … :data:`_REFRACTED` of a sample,
    :func:`_gather_beams`). Rows of an (R, ·) array gather as R contiguous 1-D takes
    (:func:`_gather_columns`).
    """
    node = table.node
    power = table.power
    selected = []
    upper = np.inf
    for lower, _ in beam_tiers:
        selected.append(np.flatnonzero(keep & (power >= lower) & (power < upper)))  # in node order
        upper = lower
    exact = layout == "exact"
    if exact:
        beam_keys = _exact_keys(table)
    # One array filled in place, row by row (a concatenation of per-tier blocks took 0.4 s and
    # twice the memory on a 0.25° table's 5.7 M beams).
    n_packed = sum(idx.size for idx in selected)
    columns = np.empty((3 if exact else 12, n_packed), dtype=np.float32)
    keys = np.empty(n_packed, dtype=np.int16) if exact else None
    tiers = []
    offset = 0
    for (_, stride), idx in zip(beam_tiers, selected):
        count = np.bincount(node[idx], minlength=table.n_nodes)
        start = offset + np.concatenate([[0], np.cumsum(count)])
        end = offset + idx.size
        if exact:
            keys[offset:end] = beam_keys.take(idx)
        else:
            columns[_E, offset:end] = table.direction[idx].T
            columns[_JT, offset:end] = table.jacobian[idx, 0].T
            columns[_JP, offset:end] = table.jacobian[idx, 1].T
        columns[_P, offset:end] = power[idx]
        columns[_GT:_GP + 1, offset:end] = table.power_grad[idx].T
        columns[_P:_GP + 1, offset:end] *= np.float32(stride)
        tiers.append(_Tier(stride, start, count))
        offset = end
    return tiers, columns, keys


def _gather_beams(columns, keys, beam):
    """The packed rows of beams ``beam`` (:func:`_tiers`): ``columns[:, beam]``, and in the exact
    layout its 15 rows, the last 12 from the exit geometry's lookup (cached, 3 072 columns) by
    the beams' keys instead of 12 more rows gathered across the table's beams (S6's plates on
    0.5°: the lattice's gathers ~1.0 of its 3.7 CPU-s)."""
    if keys is None:
        return _gather_columns(columns, beam)
    out = np.empty((_REFRACTED + 1, beam.size), dtype=np.float32)
    np.take(columns, beam, axis=1, out=out[:_G.start], mode="clip")  # (indices in range: no check, no buffer)
    np.take(_exact_lookup(), keys.take(beam), axis=1, out=out[_G.start:], mode="clip")
    return out


def _exact_keys(table):
    """Per beam of ``table`` (B,) int16: its column of :func:`_exact_lookup`, which holds its
    rows :data:`_G` … :data:`_REFRACTED`. A beam's rows depend only on its D6h element, entry
    and exit face and whether it is refracted (3 072 combinations; the face normals do not
    depend on the aspect), so a table keeps 2 bytes a beam instead of 48 (a 0.25° table's 5.7 M
    beams: 11 MB, not 277 MB), and :func:`_gather_beams` gathers them from a lookup that stays
    in cache."""
    def compute():
        g, _ = _group_elements(table)
        refracted = table.length > 1
        key = ((g.astype(np.int16) * N_FACES + table.entry_face) * N_FACES + table.exit_face) * 2 + refracted
        return key.astype(np.int16)

    return table.cached("exit_keys", compute)


@functools.cache
def _exact_lookup():
    """(12, 24·8·8·2) float32: the exact layout's rows :data:`_G` … :data:`_REFRACTED` per
    (element, entry, exit, refracted), one column each (gathered by :func:`_gather_beams`)."""
    from .exit_geometry import D6H

    normals = HexPrism(1.0).normals
    g, entry, exit_, refracted = np.meshgrid(np.arange(24), np.arange(N_FACES), np.arange(N_FACES),
                                             np.arange(2), indexing="ij")
    g, entry, exit_, refracted = (a.ravel() for a in (g, entry, exit_, refracted))
    ok = refracted[:, None] == 1
    g_rows = D6H[:, [0, 0, 1, 1, 2], [0, 1, 0, 1, 2]][g]  # the nonzero entries
    rows = np.empty((g.size, _REFRACTED + 1 - _G.start), dtype=np.float32)
    base = _G.start
    rows[:, _G.start - base:_G.stop - base] = np.where(ok, g_rows, -g_rows)
    gne = np.einsum("bij,bj->bi", D6H[g], normals[entry])
    rows[:, _GNE.start - base:_GNE.stop - base] = np.where(ok, gne, 0.0)
    rows[:, _NX.start - base:_NX.stop - base] = np.where(ok, normals[exit_], 0.0)
    rows[:, _REFRACTED - base] = refracted
    rows = np.ascontiguousarray(rows.T)  # row by row, as the gathers read it
    rows.flags.writeable = False  # shared by every table
    return rows


def _group_elements(table):
    """:func:`exit_geometry.beam_group_elements`, computed once per table object."""
    from .exit_geometry import beam_group_elements

    return table.cached("exit_group_elements", lambda: beam_group_elements(table))


def _exact_exits(o, c, n):
    """Exit directions (3, S) of gathered samples in the exact layout, and their validity (S,).

    ``e = refract(g·refract(−s, n_e), n_x)`` in float32 (:func:`exit_geometry.exit_directions`
    in float64 is the reference), with ``s`` the sample's domain direction towards the sun;
    invalid where the entry face is unlit or the exit totally reflects (external reflections
    are always valid: their power model already vanishes with the lit area).
    """
    sd = o[_SD]
    g = c[_G]
    v = np.empty_like(sd)
    np.multiply(g[0], sd[0], out=v[0])
    v[0] += g[1] * sd[1]
    np.multiply(g[2], sd[0], out=v[1])
    v[1] += g[3] * sd[1]
    np.multiply(g[4], sd[2], out=v[2])
    gne, nx = c[_GNE], c[_NX]
    inv = np.float32(1.0 / n)
    c1 = np.einsum("is,is->s", gne, v)  # n_e·s, g orthogonal
    cos1 = 1.0 - c1 * c1
    cos1 *= -(inv * inv)
    cos1 += 1.0
    np.maximum(cos1, 0.0, out=cos1)
    np.sqrt(cos1, out=cos1)
    a = c1 * inv
    a -= cos1
    t2 = v * (-inv)
    t2 += a * gne
    c2 = np.einsum("is,is->s", nx, t2)
    q = 1.0 - c2 * c2
    q *= -np.float32(n * n)
    q += 1.0
    valid = (c2 > 0.0) & (q > 0.0) & (c1 > 0.0)
    np.maximum(q, 0.0, out=q)
    np.sqrt(q, out=q)
    q -= np.float32(n) * c2
    e = t2
    e *= np.float32(n)
    e += q * nx
    valid |= c[_REFRACTED] == 0.0
    return e, valid


def _gather_columns(a, index):
    """``a[:, index]`` for a C-ordered (R, N) array: R contiguous 1-D takes."""
    return np.take(a, index, axis=1)


def _tier_samples(tiers, k, index, n_total):
    """(orientation, beam column) of every sample of one lattice chunk, over all tiers.

    Tier ``t`` evaluates its beams at the chunk's orientations whose lattice index (``index``,
    one per orientation) is below ``n_total / stride``: a prefix of the sequence, itself a net
    (:mod:`.lattice`); ``k`` is each orientation's table node.
    """
    # Orientations in one node send each beam to nearby pixels: taken node by node, the
    # splat's scatter more often hits cache lines the previous orientation brought in
    # (measured on S4: gather and splat 3–7 % faster, for an argsort of 2^15 node indices).
    by_node = np.argsort(k, kind="stable")
    samples, beams = [], []
    for tier in tiers:
        sub = by_node if tier.stride == 1 else by_node[index[by_node] < -(-n_total // tier.stride)]
        node = k[sub]
        counts = tier.count[node]
        total = int(counts.sum())
        if total == 0:
            continue
        ends = np.cumsum(counts)
        samples.append(np.repeat(sub, counts))
        beam = np.repeat(tier.start[node] - (ends - counts), counts)
        beam += np.arange(total)
        beams.append(beam)
    if not samples:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    return np.concatenate(samples), np.concatenate(beams)


def _render_oriented(table, population, s_world, disk_diameter_rad, projection, path_filter,
                     n_orientations, disk_in_samples, lattice_segment=0, beam_tiers=BEAM_TIERS,
                     wavelength_bin=None, exit_model="exact", bin_cache=None, into=None, scale=1.0,
                     wavelength_edges=None):
    """One oriented population's map on ``projection``: the lattice quadrature.

    ``n_orientations`` points of the scrambled lattice; with ``wavelength_bin = (l, L)`` the
    lattice has one more dimension, the wavelength's, and only its points in bin l of L are
    used (about n / L; with ``wavelength_edges``, :func:`lattice_wavelength_edges`, those between
    edges l and l + 1): the L wavelengths of a spectral render share one joint lattice (and,
    through ``bin_cache``, a dict kept by the caller, one computation of its bins).

    With ``into`` (a :class:`_SplatBuffer` on ``projection``, or None) the population's power,
    times ``scale`` and normalised, is splatted there and the map is None: the caller turns the
    buffer's mass into a density (and, where :func:`_population_mirror_columns` is not None, averages it with its
    mirror image) once for every population and wavelength it gathered — a spectral render
    saves two full-map passes per population and wavelength (:func:`render_table`).
    """
    from .orientation import rotations_from_unit_cube

    crystal = HexPrism(population.aspect)
    keep = _beam_mask(table, path_filter)
    fwd_beam = table.forward_mask()
    fwd_node = np.bincount(table.node[fwd_beam], weights=table.power[fwd_beam].astype(np.float64),
                           minlength=table.n_nodes)
    # Every law but `axes` has a uniform azimuth, so its map is mirror-symmetric about the
    # sun's vertical (known_values.md): average the map with its mirror image (half the
    # lattice noise, for free), or splat each beam's mirror image too.
    symmetric = population.orientation.kind != "axes"
    mirror_columns = _population_mirror_columns(population, projection, s_world)
    mirror_normal = None
    if symmetric and mirror_columns is None and abs(s_world[2]) < 1.0 - 1e-12:
        h = np.array([s_world[0], s_world[1], 0.0])
        mirror_normal = (np.array([h[1], -h[0], 0.0]) / np.linalg.norm(h)).astype(np.float32)

    # Lattice dimensions: three for the orientation, two more for the sun's position on its
    # disk when the disk is sampled (non-equirect views).
    jitter = disk_in_samples and disk_diameter_rad > 0.0
    dims = 5 if jitter else 3
    if wavelength_bin is not None:
        bin_index, n_bins = wavelength_bin
        dims += 1  # the last coordinate picks the wavelength
    total_area = 0.0
    forward = 0.0
    # First the orientations (12 float32 and a node index each), then the beams of the nodes
    # they reach: a narrow law reaches few (S4 at 0.25°: packing every beam of the table took
    # half a second of a 4 s render).
    chunks = []
    hit = np.zeros(table.n_nodes, dtype=bool)
    seeds = lattice_seeds(lattice_segment, dims)
    # A wavelength's bin holds about 1/L of the points: draw L chunks' worth at a time.
    step = ORIENTATION_CHUNK if wavelength_bin is None else ORIENTATION_CHUNK * n_bins
    for start in range(0, n_orientations, step):
        m = min(step, n_orientations - start)
        if wavelength_bin is None:
            index = np.arange(start, start + m)
            u = scrambled_sobol(start, m, dims, seeds)
        else:
            # The wavelength coordinate of the run, then the others only at this bin's points.
            bins, digits = _wavelength_bins(bin_cache, start, m, dims, seeds, n_bins, wavelength_edges)
            pick = np.flatnonzero(bins == bin_index)
            index = start + pick
            m = index.size
            if m == 0:
                continue
            u = scramble_digits(digits[pick], seeds, range(dims - 1))
        rot = rotations_from_unit_cube(population.orientation, u[:, :3])
        if jitter:
            s = _jitter_sun(s_world, disk_diameter_rad, u[:, 3], u[:, 4])
        else:
            s = np.broadcast_to(s_world, (m, 3))
        s_c = np.einsum("nji,nj->ni", rot, s)  # Rᵀ s
        area = crystal.cross_section(s_c)
        theta, phi, g = reduce_to_domain(s_c)
        k, dt, dp = table.nearest_node(theta, phi)
        total_area += area.sum()
        forward += np.sum(area * fwd_node[k])
        orient = np.empty((_ORIENT_ROWS, m), dtype=np.float32)
        orient[_MAT] = -np.matmul(rot, g).reshape(m, 9).T  # domain crystal → world, reversed
        orient[_DT] = dt
        orient[_DP] = dp
        orient[_AREA] = area
        if exit_model == "exact":
            orient[_SD] = direction_from_angles(theta, phi).T
        hit[k] = True
        chunks.append((index, k.astype(np.int32), orient))
    if into is not None and total_area > 0.0:
        factor = np.float32(scale / total_area)
        for _, _, orient in chunks:
            orient[_AREA] *= factor  # every splat's weight carries the area
    reached = keep & hit[table.node]
    layouts = [("linear", reached)]
    if exit_model == "exact":
        _, known = _group_elements(table)
        layouts = [("exact", reached & known), ("linear", reached & ~known)]
    buffer = _SplatBuffer(projection) if into is None else into
    n = np.float32(table.spec.refractive_index)
    for layout, beams in layouts:
        if not beams.any():
            continue
        tiers, columns, keys = _tiers(table, beams, beam_tiers, layout)
        for index, k, orient in chunks:
            sample, beam = _tier_samples(tiers, k, index, n_orientations)
            for b0 in range(0, sample.size, SAMPLE_BATCH):
                o = _gather_columns(orient, sample[b0:b0 + SAMPLE_BATCH])
                c = _gather_beams(columns, keys, beam[b0:b0 + SAMPLE_BATCH])
                a, b = o[_DT], o[_DP]
                pw = c[_P]  # power to first order in the cell: p + g_θ δθ + g_φ δφ
                pw += c[_GT] * a
                pw += c[_GP] * b
                np.maximum(pw, 0.0, out=pw)
                pw *= o[_AREA]
                if layout == "exact":
                    e, valid = _exact_exits(o, c, n)
                    pw *= valid
                else:  # first order: e + J_θ δθ + J_φ δφ
                    e = c[_E]
                    e += c[_JT] * a
                    e += c[_JP] * b
                view = np.einsum("ijs,js->is", o[_MAT].reshape(3, 3, -1), e)
                if mirror_normal is not None:
                    flipped = view - 2.0 * (mirror_normal @ view) * mirror_normal[:, None]
                    view = np.concatenate([view, flipped], axis=1)
                    pw = np.concatenate([pw, pw]) * np.float32(0.5)
                buffer.add_components(view[0], view[1], view[2], pw)
    if into is not None:
        return None, (forward / total_area if total_area > 0.0 else 0.0)
    out = buffer.density()
    if mirror_columns is not None:
        out = _mirror_mean(out, mirror_columns)
    if total_area <= 0.0:
        return out, 0.0
    return out / total_area, forward / total_area


def _finer_projection(projection, k):
    """The same view with k× more pixels each way, or None if the kind is not known."""
    from .projection import EquirectProjection, PinholeProjection

    if k <= 1:
        return None
    if type(projection) is EquirectProjection:
        return EquirectProjection(projection.width * k, projection.height * k)
    if type(projection) is PinholeProjection:
        return PinholeProjection(projection.forward, projection.up, projection.fov_rad,
                                 projection.width * k, projection.height * k)
    return None


#: numpy 1.25 gave ``ufunc.at`` its indexed fast path (about 10× the generic one).
_FAST_UFUNC_AT = tuple(int(p) for p in np.__version__.split(".")[:2]) >= (1, 25)


def scatter_add(target, idx, w):
    """``target[idx] += w`` in place, repeated indices summed (``target`` flat, float32 or 64).

    ``ufunc.at`` (numpy ≥ 1.25: an indexed fast path) costs in proportion to the points, with no
    map-sized result to allocate and add per call. Older numpy (a Blender that bundles one) has
    only the slow generic ``ufunc.at``: a bincount over the span of indices touched there.
    """
    if _FAST_UFUNC_AT:
        np.add.at(target, idx, w)
        return
    if idx.size == 0:
        return
    lo, hi = int(idx.min()), int(idx.max()) + 1
    target[lo:hi] += np.bincount(idx - lo, weights=w, minlength=hi - lo)


class _SplatBuffer:
    """Bilinear (tent) splats of weights into one flat accumulator; densities at the end.

    One :func:`scatter_add` per call into a buffer kept across calls (the projection's own
    ``splat`` returns a fresh density map per call, which dominates at 4 Mpixel fine grids).
    Equirect and pinhole maps accumulate on the grid padded by one pixel all round, as
    ``projection.splat`` does, so a splat's four pixels are one base index plus fixed offsets
    (no wrap or clamp per point); :meth:`mass` folds the border back (equirect: wrapped in
    longitude, clamped at the poles; pinhole: clamped). ``dtype``: the accumulator's (float32
    where a pixel sums few enough splats: :data:`LATTICE_FLOAT32_MAX_ORIENTATIONS`).
    """

    def __init__(self, projection, dtype=np.float64):
        from .projection import EquirectProjection, PinholeProjection

        self.projection = projection
        self.fast = type(projection) in (EquirectProjection, PinholeProjection)
        self.width, self.height = projection.width, projection.height
        if self.fast:
            pw = self.width + 2
            self.offsets = np.array([0, 1, pw, pw + 1], dtype=np.intp)
            self.acc = np.zeros((self.height + 2) * pw, dtype=dtype)
        else:
            self.acc = np.zeros(self.width * self.height, dtype=dtype)
        self.lo, self.hi = self.acc.size, 0  # the span of flat indices splatted so far

    def add(self, d, w):
        """Splat weights ``w`` (N,) at unit directions ``d`` (N, 3)."""
        if not self.fast:
            self.acc += (self.projection.splat(d, w, mode="bilinear") * self.projection.solid_angles()).ravel()
            self.lo, self.hi = 0, self.acc.size
            return
        d = np.asarray(d)
        self.add_components(d[:, 0], d[:, 1], d[:, 2], np.asarray(w))

    def add_components(self, dx, dy, dz, w, more=()):
        """Splat weights ``w`` (N,) at directions given by components (N,) each, in their dtype.

        Pixel coordinates and tent fractions are computed in the components' dtype (float32 on
        the lattice path); the four weights are accumulated in the buffer's dtype. ``more``: pairs
        (buffer, weights (N,)) of other buffers on the same projection to splat at the same
        points — the pixel coordinates and tents are computed once for all.
        """
        if not self.fast:
            d = np.stack([dx, dy, dz], axis=-1)
            for buf, w_b in ((self, w),) + tuple(more):
                buf.add(d, w_b)
            return
        x, y, valid = self.projection.component_pixels(dx, dy, dz)
        if valid is not None:
            x, y = x[valid], y[valid]
        # Pixel centres sit at half-integers: the dual cell's corner is floor(x − ½), which is
        # ≥ −1 and ≤ W − 1 (rows: H − 1) for coordinates in [0, W) × [0, H].
        x -= 0.5
        y -= 0.5
        col = np.floor(x)
        x -= col  # the tent fraction towards the right-hand column
        row = np.floor(y)
        y -= row
        base = row.astype(np.intp)
        base += 1
        base *= self.width + 2
        base += col.astype(np.intp)
        base += 1
        # Corner by corner (four long rows, not N rows of four): numpy's broadcasting and
        # ufunc.at run fastest on long contiguous inner loops.
        index = (base[None, :] + self.offsets[:, None]).ravel()
        span = (int(base.min()), int(base.max()) + int(self.offsets[-1]) + 1) if base.size else None
        wx0 = 1.0 - x
        weights = np.empty((4, x.size), dtype=self.acc.dtype)
        for buf, w_b in ((self, w),) + tuple(more):
            if buf.acc.shape != self.acc.shape or buf.acc.dtype != self.acc.dtype:
                raise ValueError("buffers splatted together must share their projection's layout")
            if valid is not None:
                w_b = w_b[valid]
            if span is not None:
                buf.lo, buf.hi = min(buf.lo, span[0]), max(buf.hi, span[1])
            wy1 = w_b * y
            wy0 = w_b - wy1
            np.multiply(wy0, wx0, out=weights[0])
            np.multiply(wy0, x, out=weights[1])
            np.multiply(wy1, wx0, out=weights[2])
            np.multiply(wy1, x, out=weights[3])
            scatter_add(buf.acc, index, weights.ravel())

    def clear(self):
        """Zero what was splatted (its span only), for the next map."""
        if self.hi > self.lo:
            self.acc[self.lo:self.hi] = 0.0
        self.lo, self.hi = self.acc.size, 0

    def drain_into(self, totals, weights, scratch):
        """``totals[c] += weights[c] · acc`` (``totals``: arrays of ``acc``'s size) over the span
        splatted, then :meth:`clear`: by blocks of ``scratch.size`` (:data:`MIX_BLOCK`), each
        in cache for every total and for its zeroing, instead of a pass over the span per total
        and one more to clear it."""
        for a in range(self.lo, self.hi, scratch.size):
            b = min(a + scratch.size, self.hi)
            part = self.acc[a:b]
            for total, w in zip(totals, weights):
                total[a:b] += np.multiply(part, w, out=scratch[:b - a])
            part[:] = 0.0
        self.lo, self.hi = self.acc.size, 0

    def mass(self, acc=None):
        """Accumulated weight per pixel, shape (H, W) — of ``acc`` (an accumulator of this
        buffer's layout, e.g. a sum of several buffers' ``acc``) when given."""
        acc = self.acc if acc is None else acc
        if not self.fast:
            return acc.reshape(self.height, self.width)
        return self.projection._fold(acc.reshape(self.height + 2, self.width + 2).copy())

    def density(self, acc=None):
        omega = self.projection.solid_angles_broadcast()
        mass = self.mass(acc)
        return np.divide(mass, omega, out=np.zeros(mass.shape), where=omega > 0.0)


#: Rows per block of :func:`_sum_densities` (a block's temporaries a few MB on S6's 3× grid).
DENSITY_BLOCK_ROWS = 64


def _sum_densities(parts, mirror_columns, threads=None):
    """``Σ density(acc)`` over ``parts`` = ``[(buffer, acc, mirrored), ...]`` (``acc`` in the
    buffer's layout; ``mirrored``: through :func:`_mirror_mean` first), in that order: the
    values of the buffers' :meth:`_SplatBuffer.density` summed serially.

    Padded-grid (fast) buffers of one projection go in blocks of rows on ``threads`` threads
    (:func:`runtime.run_blocks`) into one map allocated here: no full-map temporaries (S6's
    tail made ten 75 MB ones per channel on the calling thread). A block is folded by the
    projection's own ``_fold`` on its rows and their two padded neighbours, the neighbours
    zeroed unless they are the pole (or edge) rows: the same sums as the whole map's fold.
    Other layouts: the serial sum.
    """
    from .runtime import run_blocks

    buf0 = parts[0][0]
    if not all(b.fast and b.projection is buf0.projection for b, _, _ in parts):
        out = None
        for buf, acc, mirrored in parts:
            d = buf.density(acc)
            if mirrored:
                d = _mirror_mean(d, mirror_columns)
            out = d if out is None else np.add(out, d, out=out)
        return out
    proj = buf0.projection
    height, width = proj.height, proj.width
    omega = proj.solid_angles_broadcast()
    out = np.empty((height, width))

    def block(r0):
        r1 = min(height, r0 + DENSITY_BLOCK_ROWS)
        om = omega[r0:r1]
        total = None
        for _, acc, mirrored in parts:
            rows = acc.reshape(height + 2, width + 2)[r0:r1 + 2].copy()  # padded rows r0 … r1 + 1
            if r0 > 0:
                rows[0] = 0.0  # an image row of the block above, not padding
            if r1 < height:
                rows[-1] = 0.0
            d = np.divide(proj._fold(rows), om, out=np.zeros((r1 - r0, width)), where=om > 0.0)
            if mirrored:
                d = _mirror_mean(d, mirror_columns)
            total = d if total is None else np.add(total, d, out=total)
        out[r0:r1] = total

    run_blocks(block, range(0, height, DENSITY_BLOCK_ROWS), threads, name="halo-density")
    return out


def _bin_to(fine_map, fine, coarse, k):
    """Solid-angle-weighted means of k×k blocks: pixel means of ``coarse`` from ``fine``."""
    mass = (fine_map * fine.solid_angles_broadcast()).reshape(coarse.height, k, coarse.width, k).sum(axis=(1, 3))
    omega = coarse.solid_angles_broadcast()
    return np.where(omega > 0.0, mass / np.where(omega > 0.0, omega, 1.0), 0.0)


def _equirect_mirror_columns(projection, s_world):
    """Column permutation mirroring an equirect map about the sun's vertical, or None.

    Exact only when the sun's column coordinate is a whole or half pixel (the default bake's
    sun at azimuth 0 and the benchmark scenes are).
    """
    if type(projection).__name__ != "EquirectProjection" or abs(s_world[2]) >= 1.0 - 1e-12:
        return None
    width = projection.width
    u_sun = (0.5 - math.atan2(s_world[1], s_world[0]) / (2.0 * math.pi)) % 1.0
    twice = 2.0 * u_sun * width
    if abs(twice - round(twice)) > 1e-6:
        return None
    return (int(round(twice)) - 1 - np.arange(width)) % width


def _population_mirror_columns(population, projection, s_world):
    """The column permutation the lattice's map of ``population`` is averaged over at the end
    (:func:`_equirect_mirror_columns`), or None: laws with a uniform azimuth (all but ``axes``)
    are mirror-symmetric about the sun's vertical."""
    if population.orientation.kind == "axes":
        return None
    return _equirect_mirror_columns(projection, s_world)


def _mirror_mean(image, mirror_columns):
    """``(image + image[:, mirror_columns]) / 2`` for a permutation of
    :func:`_equirect_mirror_columns`, by two reversed column slices (a fancy index along the
    rows' axis takes 8× longer on a 4 Mpixel map)."""
    s = int(mirror_columns[0])  # mirror_columns[j] = (s − j) mod W: reversed, then wrapped
    out = np.empty_like(image)
    out[:, :s + 1] = image[:, s::-1]
    out[:, s + 1:] = image[:, :s:-1]
    out += image
    out *= 0.5
    return out


def _jitter_sun(s_world, disk_diameter_rad, u1, u2):
    """Sun directions spread uniformly over the solar disk (area-uniform in the tangent plane)."""
    s = np.asarray(s_world, dtype=float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(s[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(s, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1)
    r = 0.5 * disk_diameter_rad * np.sqrt(u1)
    a = 2.0 * math.pi * u2
    v = s[None, :] + np.tan(r)[:, None] * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    return v / np.linalg.norm(v, axis=1, keepdims=True)
