"""The ``cone`` integration: oriented halo maps without orientation sampling.

For every law whose density depends only on the world c-axis ``c_w = R ẑ`` (the rotation about
``c`` uniform: kinds ``plate``, ``column`` and ``random``), an orientation is parametrised by the
crystal-frame sun direction ``ω = Rᵀ s`` (polar θ from the c-axis, azimuth φ: the table's
coordinates) and the angle χ of a turn of the whole crystal about the sun direction ``s``,
``R = Rot_s(χ)·R0(ω)``; the Haar measure is ``dω dχ / 8π²``. Turning about ``s`` turns every
exit beam about ``s``, so in sun-centred polar coordinates (deviation D, position angle α from
``e1``, the unit vector ⊥ ``s`` towards the zenith, towards ``e2 = s × e1``) beam b sits at

    D_b(ω) = arccos(−e_b·ω),   α = β + α_b(ω),

with β the position angle of ``c_w`` about ``s`` and ``α_b`` the angle about ``ω``, counter-
clockwise, from the part of ``ẑ`` ⊥ ω to the part of ``−e_b`` ⊥ ω (a proper rotation keeps
oriented angles about its axis). With ``f̃(θ, β)`` the law's density of ``c_w`` per steradian,
written about ``s`` (θ = angle from ``s`` to ``c_w``, as ``ω·ẑ = s·c_w``), the phase function is

    p(D, α) = Σ_b ∫ dω A(ω) w_b(ω) f̃(θ, α − α_b(ω)) δ(D − D_b(ω)) / sin D  /  ∫ dω A(ω) g(θ),

``g(θ) = ∫ f̃ dβ``: for each ω the χ-integral is exact, a convolution along α.

Symmetry images
    ω runs over the whole sphere as the 24 D6h images ``g·ω_d`` of the table's domain; beams
    follow (``e = g e_d``). The six turns about ``ẑ`` leave θ and α_b alone; the mirror ``y → −y``
    flips α_b; ``z → −z`` composed with the mirror (a proper half-turn) sends θ → π − θ and
    α_b → α_b + π. Every law here is mirror-symmetric about the sun's vertical
    (``f̃(θ, β) = f̃(θ, −β)``), so the mirrored images give the mirror image of the map: two
    classes are integrated (θ_d and π − θ_d), and the map is added to its mirror.
Discretisation
    Kernels ``K_j(β)`` = the law's mass in θ band j × β bin: for plates a histogram of the
    c-axes of a deterministic R2 lattice (:func:`c_axes_from_unit_square`, the law's own
    inverse CDFs) in exact box bins, bands σ/16 wide and the polar grid's α step σ/8 (within
    0.125–0.25°): f̃ varies on the scale σ, but has a 1/τ cusp at zero tilt whose blur is an
    error of first order (:class:`ConeSettings`); for columns, whose f̃ has
    two narrow peaks ±β₀(θ) in β, each half measured from its own peak (so every kernel is
    centred) by Gauss quadrature of the closed-form density, two bands per table cell;
    ``random`` exactly (uniform). Table cells are cut into those bands and, per beam, into
    parts along φ (as many as keep the part's sweep in α under ``arc_target_deg``); on each
    part every beam is the table's first-order model about the part's centre, where its
    deviation and α are exact from the beam's path (:mod:`.exit_geometry`): its deviation
    spread an exact trapezoid (the part's two D-derivatives, as
    :func:`render_table.random_profile`), its α the centre's. The kernels are blended linearly
    from a few anchor kernels along their θ sequence (each anchor one map); parts are splatted
    into the two maps of their kernel's anchors (D as second-derivative impulses, tents in D
    and α) on a polar (D, α) grid; each map is convolved with its anchor along α by FFT; two
    cumulative sums along D give bin masses; the bins' power is splatted onto the caller's
    projection (:func:`polar_to_projection`).
Cost
    Parts × 16 impulses (8 for faint beams, whose parts also span a whole table row for
    columns) × 2 maps, plus one FFT convolution per anchor map over the rows its parts reach,
    plus the final splat. S3 columns at 0.5° tables, standard benchmark size: 21–22 → 7.7–8.0
    CPU s (2026-12-15, alternating runs at load 3.4 on two cores: this VM's figures run about
    1.5× high under such load); with half-1 kernels folded into half 0's maps (mirror) and the
    3-pixel splat, in the benchmark at load 1 (08:05), 5.9 CPU-s and 697 MiB for 0.480 % from
    the 2^26 lattice reference, 3.7 s for 1.10 % at 1° tables.

The result matches :func:`render_table._render_oriented`: a density in 1/sr on the given
(fine) projection, normalised by the cross-section-weighted measure, without the solar disk
(the caller convolves equirect maps), forward beams left out and returned as their fraction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import functools
import math
import threading

import numpy as np

from .beams import angle_tangents, direction_from_angles
from .crystal import HexPrism
from .render_table import MAX_CELL_SPREAD_RAD, _beam_mask, r3_lattice, scatter_add

#: Laws the cone integration covers (density a function of the world c-axis, spin uniform).
CONE_KINDS = ("random", "plate", "column")


@dataclass(frozen=True)
class ConeSettings:
    """Discretisation of :func:`render_cone`.

    Attributes
    ----------
    d_step_deg : float
        Deviation step of the polar grid.
    alpha_step_deg : float
        Position-angle step of the polar grid (and of the kernels).
    band_sigma_fraction : float
        θ-band width as a fraction of the tilt σ where f̃ is not shifted (plates). A plate's
        tilt τ is half-normal per unit τ, so f̃ has a 1/τ cusp per steradian at τ = 0 (the
        subsun's and the sundogs' peaks), and a blur of width b misplaces mass ∝ b/σ: first
        order, not second. S2 at 0.5° tables (against its 2^22 reference, box bins, α step
        0.125°): σ/8 1.03 %, σ/16 0.545 %.
    plate_alpha_sigma_fraction : float
        The polar grid's α step for ``plate`` laws, as a fraction of σ, between
        ``min_plate_alpha_step_deg`` and ``alpha_step_deg`` (the same cusp: S2 at 0.5° tables,
        bands σ/16, box bins: α step 0.25° 1.10 %, 0.125° 0.545 %).
    min_plate_alpha_step_deg : float
        Finest α step of the polar grid for plates (the maps' size and FFTs grow as 1/step).
    min_band_deg : float
        Narrowest θ band (σ → 0 puts the whole law into one band this wide).
    column_bands_per_cell : int
        θ bands per table cell for columns (f̃'s peaks are followed by the shift ±β₀(θ)).
    max_phi_parts : int
        Most parts a table cell is cut into along φ, per beam: a beam whose position angle sweeps
        an arc longer than ``arc_target_deg`` across the cell gets ``⌈arc / target⌉`` parts.
    arc_target_deg : float
        Longest sky arc (along α) one part of a cell may sweep.
    column_arc_target_deg : float
        The same for ``column`` laws, whose kernels (many degrees wide in α: the position angle
        of a horizontal c-axis about the sun moves fast with its azimuth) smooth a part's sweep:
        S3 at 0.5° 0.268 % from its 0.25° map at 0.1°, 0.270 % at 0.4°, 0.282 % at 1°, for
        18 → 12 CPU-s (plates' kernels are about σ wide: S2 0.1° → 0.2° costs 0.04 %). S6 (the
        columns a fifth of the light, 1° tables, 2026-12-25): 0.478 % at 0.4°, 0.482 % at 0.8°
        for 0.92× the render's time, 0.487 % at 1.2°.
    kernel_samples : int
        Lattice points for the c-axis histogram of plate and column laws.
    kernel_tol : float
        Kernels between two anchor kernels are blended from them (each anchor is one map, one
        FFT) while each one's L1 shape error × its mass stays below this × the mean kernel
        mass: the map's error from blending is below this fraction.
    column_kernel_tol : float
        The same for ``column`` laws, whose blending was most of the cone's floor: 0.01 → 0.001
        (2026-12-22, against the 2^26 lattice reference) took S3 at 0.5° tables 0.480 → 0.411 %,
        at 0.7° 0.759 → 0.702 %, at 0.25° 0.341 → 0.254 % (anchors 50 → 101, each one FFT);
        0.0003 gains 0.003 % more. Plates gain nothing from it (S2 at 0.5° 1.654 → 1.651 %,
        at 1° 2.9 → 3.8 CPU-s).
    splat_spacing_px : float
        Largest spacing, in pixels, of the points a polar bin's power is splatted from. Three
        suits maps the caller convolves with the solar disk (0.53° = 4 fine pixels smooths
        it; S2: 1.72% against the lattice at 2^21 at two pixels instead of 1.90% at one; against
        the 0.25° references at 0.5° tables, two → three pixels: S2 1.694 → 1.654 %, S3 0.483 →
        0.480 %, and cheaper); a point sun gets one (render_cone).
    alpha_tent : bool
        Splat parts with a tent in α (else at the nearest bin: half the impulses; the kernels,
        a degree or more wide, smooth the quarter-degree rounding).
    faint_power, faint_arc_factor : float
        Beams carrying less than ``faint_power`` of the intercepted power at their node (at
        1° cells: 70% of the beams, 2–3% of the power, and the fastest-moving ones) may sweep
        ``faint_arc_factor`` times the arc per part.
    faint_alpha_tent : bool
        Splat the faint beams' parts with a tent in α (else at the nearest bin, as
        ``alpha_tent`` = False does for every part: S3 at 0.5° 0.270 → 0.272 % from its 0.25°
        map, S2 1.696 → 1.694 % from its reference, 13–20 % less CPU).
    faint_rows : tuple of str
        Law kinds whose faint beams get one part per table row in θ (its kernel the row's bands'
        summed kernels, the first band's shape), not one per band: S3 at 0.5° 0.272 → 0.280 %,
        18 % less CPU; plates' bands do not merge as well (S2 +0.09 % at σ/8 bands, 0.545 →
        0.672 % at σ/16 for 2 % less CPU).
    exact_exits : bool
        A part's deviation and position angle at its centre exactly from the beam's path
        (:mod:`.exit_geometry`; its spread stays first order), else the node's first-order model.
    faint_nearest_anchor : bool
        Splat the faint beams' parts into their kernel's nearest anchor map only (else into
        both anchors it is blended from): S3 at 0.5° 145 → 124 M impulses, 0.4114 → 0.4111 %
        from the 2^26 reference.
    alpha_band_tol : float
        0 (default): every anchor map on the polar grid's α step. Above 0: an anchor whose
        kernel is smooth enough in α (a unit impulse's response moves by less than this L1
        fraction, :func:`_alpha_decimation`) takes its impulses, as tents, on an α grid up to
        ``max_alpha_decimation`` times coarser, whose spectrum feeds the low frequencies of
        the fine accumulator (tents corrected to the fine grid's, :meth:`_PolarAccumulator.add_maps`):
        its map, FFTs and accumulation shrink by that factor. S6's columns (1° table, sun 25°,
        one wavelength; 2026-12-25, a noisy VM): at 0.01, 31 of 39 anchor maps on grids 2–8×
        coarser, the polar map moved by 0.17 % (L1; 0.12 % after a disk-wide blur in D), per node
        1.47 → 1.38 CPU-s (medians of six alternating rounds; the coarse tents cost part of what
        the FFTs save); S6 (standard metric, cone 5 λ + plates' lattice 2^20 on 0.5°): 0.478 →
        0.479 / 0.480 / 0.486 % at 0.005 / 0.01 / 0.02. Plates' kernels (≈ σ wide) stay fine at
        0.01. Whole S6 renders were slower with it (1.11× the wall time, five paired rounds)
        while coarse maps took blocks of their own size (:class:`_AnchorMaps`); with every
        map a prefix of one block size (2026-12-25, after the folded slots' twins): a column
        node 0.808× the CPU at 0.01, 0.836× at 0.005 (ten alternating rounds, one thread),
        whole S6 renders at 0.01 0.87× and 0.99× in two sets of paired rounds (a noisy VM);
        with ``column_arc_target_deg`` 0.8, 0.483 % at 0.724× the node's CPU and 0.917× the
        render's wall time (eight paired rounds). Off by default: the references are on the
        fine grid (their specifications take the defaults).
    max_alpha_decimation : int
        Coarsest α grid of an anchor map, in polar-grid steps.
    """

    d_step_deg: float = 0.1
    alpha_step_deg: float = 0.25
    band_sigma_fraction: float = 0.0625
    plate_alpha_sigma_fraction: float = 0.125
    min_plate_alpha_step_deg: float = 0.125
    min_band_deg: float = 0.02
    column_bands_per_cell: int = 2
    max_phi_parts: int = 8
    arc_target_deg: float = 0.1
    column_arc_target_deg: float = 0.4
    kernel_samples: int = 1 << 20
    kernel_tol: float = 0.01
    column_kernel_tol: float = 0.001
    splat_spacing_px: float = 3.0
    faint_power: float = 1e-3
    alpha_tent: bool = True
    faint_arc_factor: float = 4.0
    faint_alpha_tent: bool = False
    faint_rows: tuple = ("column",)
    exact_exits: bool = True
    faint_nearest_anchor: bool = True
    alpha_band_tol: float = 0.0
    max_alpha_decimation: int = 8


DEFAULT_SETTINGS = ConeSettings()


def cone_supported(orientation):
    """True when :func:`render_cone` can integrate the law of ``orientation`` (see CONE_KINDS)."""
    return orientation.kind in CONE_KINDS


# --- frames ---------------------------------------------------------------------------------

def sun_frame(s_world):
    """``(s, e1, e2)``: unit sun direction, e1 ⊥ s towards the zenith, e2 = s × e1 (world frame).

    With the sun at the zenith e1 is world +X (every law here is symmetric about the vertical).
    """
    s = np.asarray(s_world, dtype=float)
    s = s / np.linalg.norm(s)
    z = np.array([0.0, 0.0, 1.0])
    e1 = z - s[2] * s
    n = np.linalg.norm(e1)
    if n < 1e-9:
        e1 = np.array([1.0, 0.0, 0.0]) - s[0] * s
        n = np.linalg.norm(e1)
    e1 = e1 / n
    return s, e1, np.cross(s, e1)


def position_angle(omega, v):
    """Angle about ``omega`` (unit, (N, 3)), counter-clockwise, from ẑ's part ⊥ ω to v's part ⊥ ω."""
    y = omega[:, 1] * v[:, 0] - omega[:, 0] * v[:, 1]  # ω·(ẑ × v)
    x = v[:, 2] - omega[:, 2] * np.einsum("nk,nk->n", omega, v)
    return np.arctan2(y, x)


def _beam_geometry(table, keep, row=None):
    """Deviation, position angle and their (θ, φ) derivatives of every kept beam at its node.

    They depend on the table alone: computed once per table object, row by row as renders ask
    for them (the derivatives kept in float32, 32 bytes a beam: 46 MB for a whole 0.5° aspect-2
    table), then selected: an animation's sun elevations, or repeated renders, share them.
    ``row``: every beam's θ row (``table.node // n_φ``), if the caller has it.
    """
    n = table.node.size
    store = table.cached("cone_beam_geometry", lambda: {
        "done": np.zeros(table.theta_rad.size, dtype=bool), "dev": np.empty(n), "alpha": np.empty(n),
        "grad_d": np.empty((n, 2), dtype=np.float32), "grad_a": np.empty((n, 2), dtype=np.float32)})
    if row is None:
        row = table.node // table.phi_rad.size
    need = np.zeros(table.theta_rad.size, dtype=bool)
    need[row[keep]] = True
    todo = np.flatnonzero(need & ~store["done"])
    if todo.size:
        beams = np.flatnonzero(np.isin(row, todo))
        for a in range(0, beams.size, 1 << 20):  # bounds the float64 temporaries
            sl = beams[a:a + (1 << 20)]
            store["dev"][sl], store["grad_d"][sl], store["alpha"][sl], store["grad_a"][sl] = _node_geometry(table, sl)
        store["done"][todo] = True
    return (table.node[keep], store["dev"][keep], store["grad_d"][keep].astype(np.float64), store["alpha"][keep],
            store["grad_a"][keep].astype(np.float64))


def _node_geometry(table, keep):
    """Deviation, position angle and their (θ, φ) derivatives of beams ``keep`` (any index).

    Component by component on contiguous 1-D arrays (strided (N, 3) columns are slower: S3's
    0.5° table, 2^20 beams, 0.56 → 0.40 CPU-s; equal to rounding away from D = 0 and π).
    """
    node = table.node[keep]
    s = table.node_directions()
    tan = angle_tangents(s)
    om = [np.ascontiguousarray(s[:, k])[node] for k in range(3)]
    tq = [[np.ascontiguousarray(tan[:, q, k])[node] for k in range(3)] for q in range(2)]
    e_all = table.direction[keep]
    e = [e_all[:, k].astype(np.float64) for k in range(3)]
    jac_all = table.jacobian[keep]
    jac = [[jac_all[:, q, k].astype(np.float64) for k in range(3)] for q in range(2)]
    cos_d = np.clip(-(om[0] * e[0] + om[1] * e[1] + om[2] * e[2]), -1.0, 1.0)
    dev = np.arccos(cos_d)
    sin_d = np.sqrt(np.maximum(1.0 - cos_d * cos_d, 1e-30))
    grad_d = np.empty((node.size, 2))
    for q in range(2):
        dcos = -(tq[q][0] * e[0] + tq[q][1] * e[1] + tq[q][2] * e[2]
                 + om[0] * jac[q][0] + om[1] * jac[q][1] + om[2] * jac[q][2])
        grad_d[:, q] = -dcos / sin_d
    # α = atan2(y, x), y = ω·(ẑ × v), x = v_z − ω_z (ω·v), v = −e; differentiated along the
    # node's tangents (dω = tq, ⊥ ω) with dv = −jac: dα = (x dy − y dx) / (x² + y²).
    v = [-c for c in e]
    ov = om[0] * v[0] + om[1] * v[1] + om[2] * v[2]
    y = om[1] * v[0] - om[0] * v[1]
    x = v[2] - om[2] * ov
    alpha = np.arctan2(y, x)
    r2 = np.maximum(x * x + y * y, 1e-30)
    grad_a = np.empty_like(grad_d)
    for q in range(2):
        dw, dv = tq[q], [-c for c in jac[q]]
        dy = dw[1] * v[0] + om[1] * dv[0] - dw[0] * v[1] - om[0] * dv[1]
        dov = dw[0] * v[0] + dw[1] * v[1] + dw[2] * v[2] + om[0] * dv[0] + om[1] * dv[1] + om[2] * dv[2]
        dx = dv[2] - dw[2] * ov - om[2] * dov
        grad_a[:, q] = (x * dy - y * dx) / r2
    # Near θ = 0 the position angle is singular; there the law's kernel is uniform in β
    # (random) or the beams move by a full turn: keep the derivative bounded.
    grad_a = np.clip(grad_a, -50.0, 50.0)
    return dev, grad_d, alpha, grad_a


# --- kernels -----------------------------------------------------------------------------------

def column_peak_rad(theta_rad, s_world):
    """Position angle β₀(θ) ∈ [0, π] of the horizontal c-axes at angle θ from the sun.

    ``c_w(θ, β)·ẑ = cos θ·s_z + sin θ·cos β·(e1·ẑ) = 0`` gives ``cos β₀ = −cot θ·s_z / (e1·ẑ)``
    (clipped: where no horizontal axis lies at θ the nearest position angle, 0 or π).
    """
    s, e1, _ = sun_frame(s_world)
    t = np.asarray(theta_rad, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = -np.cos(t) * s[2] / (np.sin(t) * e1[2])
    return np.arccos(np.clip(np.nan_to_num(c, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0))


def kernel_split(orientation, s_world):
    """True when f̃ has two peaks ±β₀(θ) to follow (columns; not with the sun at the zenith)."""
    return orientation.kind == "column" and abs(sun_frame(s_world)[1][2]) > 1e-6


def c_axes_from_unit_square(orientation, u):
    """World c-axes of the law at points ``u`` (N, 2) of the unit square, shape (N, 3).

    The third column of :func:`orientation.rotations_from_unit_cube` (its ``u₂``, the spin
    about the c-axis, does not move the axis), in closed form: plates
    ``Rz(ψ)·Ry(τ)·ẑ = (sin τ cos ψ, sin τ sin ψ, cos τ)``, columns
    ``(cos ε cos φ, cos ε sin φ, sin ε)``.
    """
    from .orientation import _half_normal, _normal

    u = np.asarray(u, dtype=float)
    sigma = float(orientation.tilt_sigma_rad)
    az = 2.0 * math.pi * u[:, 1]
    if orientation.kind == "plate":
        tilt = _half_normal(u[:, 0], sigma)
        return np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], axis=1)
    if orientation.kind == "column":
        el = _normal(u[:, 0], 0.0, sigma)
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    raise ValueError(f"no closed-form c-axis for orientation kind {orientation.kind!r}")


#: Kernels of the last few (law, sun, bands, α step, samples): a spectral render asks for the same
#: ones once per wavelength (S6's columns: 0.2 CPU-s each time).
_KERNEL_CACHE = {}
_KERNEL_LOCK = threading.Lock()
KERNEL_CACHE_SIZE = 8


def _memo(cache, size, key, compute):
    """``cache[key]``, else ``compute()`` stored there (the oldest entry dropped beyond ``size``),
    under one lock: a spectral render's wavelengths run on worker threads, and the second to ask
    waits for the first's result instead of computing it again."""
    with _KERNEL_LOCK:
        hit = cache.get(key)
        if hit is None:
            hit = compute()
            while len(cache) >= size:
                cache.pop(next(iter(cache)))
            cache[key] = hit
    return hit


def _read_only(*arrays):
    """The arrays, made read-only (results shared through a cache)."""
    for a in arrays:
        a.setflags(write=False)
    return arrays


def _cached_law_kernels(orientation, s_world, edges_rad, alpha_step_rad, samples):
    """:func:`law_kernels`, kept for its exact inputs (read-only result)."""
    s = np.asarray(s_world, dtype=float)
    e = np.asarray(edges_rad, dtype=float)
    key = (orientation, s.tobytes(), e.tobytes(), float(alpha_step_rad), int(samples))
    return _memo(_KERNEL_CACHE, KERNEL_CACHE_SIZE, key,
                 lambda: _read_only(law_kernels(orientation, s, e, alpha_step_rad, samples))[0])


#: Anchor plans (:func:`_plan_kernels`, :func:`_alpha_decimation`) of the last few kernel sets:
#: a spectral render's wavelength nodes share their kernels (S6's column node: 50 ms of 0.9 s
#: for the decimation probes alone).
_PLAN_CACHE = {}
PLAN_CACHE_SIZE = 8


def _cached_plan(planned, roll, tol, alpha_band_tol, max_decimation):
    """``(_plan_kernels(planned, roll, tol), _alpha_decimation(shapes, alpha_band_tol,
    max_decimation))``, kept for its exact inputs (read-only arrays)."""
    key = (planned.shape, planned.tobytes(), bool(roll), float(tol), float(alpha_band_tol), int(max_decimation))

    def compute():
        plan = _read_only(*_plan_kernels(planned, roll, tol))
        return plan, _read_only(_alpha_decimation(plan[5], alpha_band_tol, max_decimation))[0]

    return _memo(_PLAN_CACHE, PLAN_CACHE_SIZE, key, compute)


def law_kernels(orientation, s_world, edges_rad, alpha_step_rad, samples):
    """Mass of the law's c-axis in bands of θ (from s) × bins of position angle about s.

    Returns
    -------
    ndarray, shape (H, nbands, nα)
        Band j covers θ ∈ [edges[j], edges[j+1]) (``edges_rad`` over [0, π]). With one half
        (H = 1) bin a covers
        β ∈ [a·Δα, (a+1)·Δα); split laws (:func:`kernel_split`, H = 2) measure β from the
        peak of their half, ``y = β ∓ β₀(θ)`` (half 0: β ∈ [0, π), half 1: β ∈ [π, 2π)), so
        every kernel is centred whatever θ. Sums to 1.
    """
    edges = np.asarray(edges_rad, dtype=float)
    n_bands = edges.size - 1
    n_alpha = int(round(2.0 * math.pi / alpha_step_rad))
    s, e1, e2 = sun_frame(s_world)
    if orientation.kind == "random":
        band_mass = 0.5 * (np.cos(edges[:-1]) - np.cos(edges[1:]))
        return np.repeat(band_mass[:, None] / n_alpha, n_alpha, axis=1)[None]
    split = kernel_split(orientation, s_world)
    sigma = float(orientation.tilt_sigma_rad)
    if split and sigma >= alpha_step_rad:
        return _column_kernels(sigma, s_world, edges, n_alpha)

    halves = 2 if split else 1
    size = n_bands * n_alpha
    hist = np.zeros(halves * size)
    chunk = 1 << 18
    for start in range(0, samples, chunk):
        m = min(chunk, samples - start)
        c = c_axes_from_unit_square(orientation, r3_lattice(m, dims=2, start=start))
        theta = np.arccos(np.clip(c @ s, -1.0, 1.0))
        beta = np.mod(np.arctan2(c @ e2, c @ e1), 2.0 * math.pi)
        half = np.zeros(m, dtype=np.int64)
        if split:
            b0 = column_peak_rad(theta, s_world)
            half = (beta >= math.pi).astype(np.int64)
            beta = np.mod(np.where(half == 0, beta - b0, beta + b0), 2.0 * math.pi)
        # Bands: exact (a band is a box in θ already). Bins: split laws a tent, since a
        # lattice's counts per narrow bin fluctuate by a few points and the tent smooths that
        # aliasing away; plates exact boxes: the tent's extra bin of blur lies on f̃'s cusp
        # (S2 at 0.5° tables 1.653 → 1.452 %, and the same at 2^22 and 2^24 samples: the
        # lattice's counts are not the noise).
        jj = np.clip(np.searchsorted(edges, theta, side="right") - 1, 0, n_bands - 1)
        base = half * size + jj * n_alpha
        if not split:
            a0 = np.floor(beta / alpha_step_rad).astype(np.int64) % n_alpha
            hist += np.bincount(base + a0, minlength=halves * size)
            continue
        y = beta / alpha_step_rad - 0.5
        a0 = np.floor(y).astype(np.int64)
        fa = y - a0
        a0 %= n_alpha
        a1 = (a0 + 1) % n_alpha
        hist += np.bincount(base + a0, weights=1.0 - fa, minlength=halves * size)
        hist += np.bincount(base + a1, weights=fa, minlength=halves * size)
    return hist.reshape(halves, n_bands, n_alpha) / samples


#: Gauss–Legendre nodes and weights on [−½, ½] (two points: exact for cubics).
_GL2 = (np.array([-0.5 / math.sqrt(3.0), 0.5 / math.sqrt(3.0)]), np.array([0.5, 0.5]))


def _column_kernels(sigma_rad, s_world, edges, n_alpha):
    """Column kernels by quadrature (the lattice histogram is too noisy for ~500 narrow kernels).

    ``f̃(θ, β) = φ_σ(ε) / (2π cos ε)`` with the c-axis elevation
    ``sin ε = cos θ·s_z + sin θ·cos β·(e1·ẑ)`` (elevation normal N(0, σ), azimuth uniform: the
    density per steradian of ``column``, :func:`orientation._column`). Half 0 is measured from
    its peak, ``β = β₀(θ) + y`` over β ∈ [0, π); half 1 is its mirror image (f̃ is even in β).
    Two Gauss points per band and per bin (kernels are at least σ wide, σ ≥ one bin).
    """
    s, e1, _ = sun_frame(s_world)
    a_step = 2.0 * math.pi / n_alpha
    x, w = _GL2
    width = np.diff(edges)
    theta = (0.5 * (edges[:-1] + edges[1:]))[:, None] + width[:, None] * x[None, :]  # (nb, 2)
    tw = width[:, None] * w[None, :] * np.sin(theta)
    b0 = column_peak_rad(theta, s_world)
    y = ((np.arange(n_alpha) + 0.5)[:, None] + x[None, :]) * a_step  # (nα, 2), in [0, 2π)
    y = np.where(y >= math.pi, y - 2.0 * math.pi, y)
    beta = b0[:, :, None, None] + y[None, None, :, :]  # (nb, 2, nα, 2)
    inside = (beta >= 0.0) & (beta < math.pi)
    z = np.cos(theta)[:, :, None, None] * s[2] + np.sin(theta)[:, :, None, None] * np.cos(beta) * e1[2]
    z = np.clip(z, -1.0, 1.0)
    eps = np.arcsin(z)
    dens = np.exp(-0.5 * (eps / sigma_rad) ** 2) / (math.sqrt(2.0 * math.pi) * sigma_rad * 2.0 * math.pi
                                                     * np.maximum(np.sqrt(1.0 - z * z), 1e-12))
    mass = np.einsum("jt,jtau,u->ja", tw, np.where(inside, dens, 0.0), w * a_step)
    return np.stack([mass, mass[:, ::-1]])


def _plan_kernels(kern, roll, tol):
    """Roll the kernels and pick anchors to blend them from (see module docstring).

    Parameters
    ----------
    kern : ndarray (K, nα)
        Kernel masses per bin; bin a at offset (a + ½)Δα.
    roll : bool
        Roll each kernel to the bin of its centroid (split kernels are centred already).
    tol : float
        ``ConeSettings.kernel_tol``.

    Returns
    -------
    src : live kernels (indices into ``kern``); shift : their roll in bins; lo, hi : the two
    maps (anchors) each kernel blends, weights 1 − lam and lam; shapes (G, nα): each map's
    kernel (unit mass, centred at bin 0); mass (live,).
    """
    K, n_alpha = kern.shape
    ang = (np.arange(n_alpha) + 0.5) * (2.0 * math.pi / n_alpha)
    src = np.arange(K)
    kk = kern
    mass = kk.sum(axis=1)
    live = mass > 1e-14 * max(mass.sum(), 1e-300)
    src, kk, mass = src[live], kk[live], mass[live]
    z = kk @ np.exp(1j * ang)
    shift = np.where(np.abs(z) > 1e-12 * mass, np.round(np.angle(z) / (2.0 * math.pi / n_alpha) - 0.5), 0.0).astype(np.int64)
    if not roll:
        shift[:] = 0
    rolled = np.stack([np.roll(kk[i], -shift[i]) for i in range(kk.shape[0])]) if kk.shape[0] else kk
    norm = rolled / mass[:, None]
    # Anchors along the kernel sequence (neighbouring bands of one class and half): every
    # kernel between two anchors is their linear blend (least-squares weight), accepted while
    # each one's L1 shape error × its mass stays below tol × the mean mass, so the map's error
    # from the blends stays below tol. Each anchor is one map (one FFT); a part feeds two.
    n = src.size
    allowed = tol * mass.mean() / mass if n else mass
    lo = np.arange(n)
    hi = np.arange(n)
    lam = np.zeros(n)
    anchors = [0] if n else []

    def blend(k0, c):
        """Weights of kernels k0+1 … c−1 blended from k0 and c, or None if one is off."""
        d = norm[c] - norm[k0]
        inner = norm[k0 + 1:c]
        w = np.clip(((inner - norm[k0]) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        err = np.abs(inner - norm[k0] - w[:, None] * d[None, :]).sum(axis=1)
        return w if np.all(err <= allowed[k0 + 1:c]) else None

    k0 = 0
    while k0 < n - 1:
        # The next anchor: the farthest kernel c found by doubling the gap, then bisecting,
        # whose blends with k0 hold every kernel between (each accepted span is checked, so
        # the bound holds even where feasibility is not monotone in c). Cost ∝ log of the gap.
        k1, best = k0 + 1, None
        bad = n
        step = 1
        while k1 + step < n:
            w = blend(k0, k1 + step)
            if w is None:
                bad = k1 + step
                break
            k1, best = k1 + step, w
            step *= 2
        while bad - k1 > 1:
            c = (k1 + bad) // 2
            w = blend(k0, c)
            if w is None:
                bad = c
            else:
                k1, best = c, w
        if best is not None:
            lo[k0 + 1:k1] = len(anchors) - 1
            hi[k0 + 1:k1] = len(anchors)
            lam[k0 + 1:k1] = best
        anchors.append(k1)
        k0 = k1
    index = {k: i for i, k in enumerate(anchors)}
    for k in anchors:
        lo[k] = hi[k] = index[k]
    shapes = norm[np.asarray(anchors, dtype=np.int64)] if n else np.zeros((0, n_alpha))
    return src, shift, lo, hi, lam, shapes, mass


# --- splatting ---------------------------------------------------------------------------------

def _tent_response(k, n):
    """Mean DFT response at frequencies ``k`` of tent splats on an n-point circular grid:
    sinc²(πk/n) (the tent's transform; an impulse's sub-bin position averaged)."""
    x = np.pi * np.asarray(k, dtype=float) / n
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(x == 0.0, 1.0, np.sin(x) / np.where(x == 0.0, 1.0, x))
    return r * r


def _coarse_filter(kernel_hat, n_alpha, factor):
    """The spectrum :meth:`_PolarAccumulator.add_maps` multiplies a map's by when the map is on
    an α grid ``factor`` times coarser (``kernel_hat``: the kernel's rfft on the fine grid)."""
    n_c = n_alpha // factor
    k = np.arange(n_c // 2 + 1)
    phase = np.exp(-1j * np.pi * k * (factor - 1) / n_alpha)
    return kernel_hat[:k.size] * phase * (_tent_response(k, n_alpha) / _tent_response(k, n_c))


#: Sub-bin impulse positions per coarse cell at which :func:`_alpha_decimation` compares the paths.
DECIMATION_PROBES = 16


def _alpha_decimation(shapes, tol, max_factor):
    """Per anchor kernel (rows of ``shapes``, unit mass on n_α bins) the coarsest α grid factor
    f (a divisor of n_α, ≤ ``max_factor``, ≥ 16 coarse bins) at which its map may be splatted
    (:attr:`ConeSettings.alpha_band_tol`); 1 where none qualifies or ``tol`` ≤ 0.

    A factor qualifies when the coarse path (:func:`_coarse_impulses`, :meth:`_PolarAccumulator.add_maps`)
    gives a unit impulse's convolved response within ``tol`` in L1 of the fine path's
    (:func:`_alpha_impulses`, :meth:`_PolarAccumulator.add_maps`), averaged over
    :data:`DECIMATION_PROBES` sub-bin positions across a coarse cell: the map is linear in
    its impulses, so that is the fraction of the anchor's map the factor moves (its spectrum
    truncated at the coarse Nyquist frequency and the coarse tents' aliases, both)."""
    g, n_alpha = shapes.shape
    out = np.ones(g, dtype=np.int64)
    if tol <= 0.0 or g == 0:
        return out
    factors = [f for f in range(int(max_factor), 1, -1) if n_alpha % f == 0 and n_alpha // f >= 16]
    spec = np.fft.rfft(shapes, axis=1)
    probes = {}
    # one unit impulse per probe row, splatted as the render splats them
    row = np.arange(DECIMATION_PROBES)[:, None]
    one = np.ones((DECIMATION_PROBES, 1))
    for f in factors:
        x = (np.arange(DECIMATION_PROBES) + 0.5) / DECIMATION_PROBES * f + n_alpha // 2
        n_c = n_alpha // f
        fine = np.zeros(DECIMATION_PROBES * n_alpha)
        idx, w = _alpha_impulses(row * n_alpha, one, x, n_alpha)
        np.add.at(fine, idx.ravel(), w.ravel())
        coarse = np.zeros(DECIMATION_PROBES * n_c)
        idx, w = _coarse_impulses(row, one, x, n_alpha, f)
        np.add.at(coarse, idx.ravel(), w.ravel())
        probes[f] = (np.fft.rfft(fine.reshape(-1, n_alpha), axis=1), np.fft.rfft(coarse.reshape(-1, n_c), axis=1))
    for i in range(g):
        for f in factors:
            fine_hat, coarse_hat = probes[f]
            want = np.fft.irfft(fine_hat * spec[i][None, :], n=n_alpha, axis=1)
            got_hat = np.zeros_like(fine_hat)
            got_hat[:, :coarse_hat.shape[1]] = coarse_hat * _coarse_filter(spec[i], n_alpha, f)[None, :]
            got = np.fft.irfft(got_hat, n=n_alpha, axis=1)
            if float(np.abs(got - want).sum(axis=1).mean()) <= tol:
                out[i] = f
                break
    return out


#: Polar rows per FFT batch of :meth:`_PolarAccumulator.add_maps` (S6's column node, one
#: wavelength, single thread, alternating rounds: 1.32 → 1.27 CPU-s at 128, 2026-12-25).
ADD_ROW_BLOCK = 128


class _PolarAccumulator:
    """Second-derivative (in D) impulse maps on the polar grid, convolved along α by FFT."""

    def __init__(self, n_d, n_alpha, pad):
        self.n_d, self.n_alpha, self.pad = n_d, n_alpha, pad
        self.rows = n_d + 2 * pad
        self.acc_hat = np.zeros((self.rows, n_alpha // 2 + 1), dtype=np.complex128)

    def add_maps(self, items, clear=False):
        """Convolve impulse maps along α with their kernels and add them: ``items`` of ``(m,
        kernel, lo, hi, factor)``, ``m`` flat, only its rows ``lo:hi`` holding impulses (S3 at
        0.5°: 72 % of them, the padding mostly empty); ``clear``: each map's rows ``lo:hi``
        zeroed once read.

        ``factor`` > 1: ``m`` is on an α grid that many times coarser (tents at the coarse
        nodes, node j at fine position j·factor + (factor − 1)/2); its spectrum, with the node
        offset's phase, the coarse tent's mean response replaced by the fine one's and the
        kernel's (:func:`_coarse_filter`), is added to the accumulator's lowest
        ``n_α/(2·factor) + 1`` frequencies (the kernel holds nothing above them:
        :func:`_alpha_decimation`).

        By blocks of rows, every map's block in turn: a block of the spectra is read and written
        once for all the maps, and a map's block is zeroed while in cache (the anchors a batch
        of parts ends; a pass over the accumulator per map and one more over each map to zero it
        cost memory bandwidth, which the two cores of a small machine share). Each row's FFT is
        the same computed alone, and each spectrum bin takes the maps' terms in their order."""
        work = []
        for m, kernel, lo, hi, factor in items:
            hi = self.rows if hi is None else min(hi, self.rows)
            lo = max(lo, 0)
            if hi <= lo:
                continue
            kernel_hat = np.fft.rfft(kernel)
            filt = kernel_hat if factor == 1 else _coarse_filter(kernel_hat, self.n_alpha, factor)
            work.append((m.reshape(self.rows, self.n_alpha // factor), filt, lo, hi))
        if not work:
            return
        start = min(w[2] for w in work)
        stop = max(w[3] for w in work)
        # Row blocks (their spectra stay in cache), empty rows skipped: S6's column maps hold
        # impulses in 76 % of the rows of their spans.
        for a0 in range(start, stop, ADD_ROW_BLOCK):
            b0 = min(a0 + ADD_ROW_BLOCK, stop)
            for m, filt, lo, hi in work:
                a, b = max(a0, lo), min(b0, hi)
                if b <= a:
                    continue
                block = m[a:b]
                # rows with any bit set (−0.0 counts: a wasted FFT, the same sum); an integer
                # OR-reduce reads the block at memory speed (any() casts it to bool: 3.7×)
                live = np.flatnonzero(np.bitwise_or.reduce(block.view(np.int64), axis=1))
                if live.size:
                    rows = slice(a, b) if live.size == b - a else a + live
                    spec = np.fft.rfft(m[rows], axis=1)
                    spec *= filt
                    self.acc_hat[rows, :filt.size] += spec
                    if clear:
                        block[:] = 0.0

    def masses(self, d_step):
        d2 = np.fft.irfft(self.acc_hat, n=self.n_alpha, axis=1)
        slope = np.cumsum(d2, axis=0)
        mass = (np.cumsum(slope, axis=0) - slope) * (d_step * d_step)
        k, pad = self.n_d, self.pad
        out = mass[pad:pad + k].copy()
        # Mass the linear model puts below D = 0 or above π folds back (through the pole of
        # the polar grid: α → α + π).
        below = mass[:pad][::-1]
        out[:below.shape[0]] += np.roll(below[:k], self.n_alpha // 2, axis=1)
        above = mass[pad + k:]
        out[k - above.shape[0]:] += np.roll(above[::-1], self.n_alpha // 2, axis=1)
        return np.maximum(out, 0.0)


#: Cell parts splatted per batch (bounds memory: 16 impulses each, and the anchor maps a batch's
#: bands feed stay allocated until it ends). S3 at 0.5°, fresh process, same map: peak RSS 1537
#: MB at 2^18, 1204 at 2^16, 919 at 2^15, 812 at 2^14, CPU the same within ±1 s (2026-12-15).
PARTS_PER_CHUNK = 1 << 15


def _band_parts(table, geo, bands, row_all_band, edges, p_lo, p_hi, crystal, norm, d_step, pad, rows,
                exact=None, keep_rows=None, faint_power=0.0, faint_rows=None):
    """Every part (beam of a band's θ row × its φ parts) of ``bands``: geometry shared by the
    kernels of a band (classes and halves differ only in α and in their kernel).

    Returns
    -------
    jb : band of each part; al : its position angle α_b at the part's centre; th_c : its θ_d;
    i0, f, amp : (n, 4) D-impulses (bins, tent fractions, signed amplitudes incl. the weight);
    faint : whether the part's beam carries less than ``faint_power`` at its node.

    ``faint_rows = (emit, lo, hi)`` (per band, :func:`_faint_row_groups`): a faint beam has parts
    only in bands with ``emit``, spanning θ ∈ [lo, hi] there (its whole θ row).
    """
    node, dev, grad_d, alpha, grad_a, power, pgrad, order, row_start, n_parts = geo
    n_phi = table.phi_rad.size
    rows_b = row_all_band[bands]
    count = row_start[rows_b + 1] - row_start[rows_b]
    jb = np.repeat(bands, count)
    first = np.repeat(row_start[rows_b] - np.concatenate([[0], np.cumsum(count)[:-1]]), count)
    bsel = order[first + np.arange(jb.size)]
    faint = power[bsel] < faint_power
    if faint_rows is not None:
        keep = ~faint | faint_rows[0][jb]
        jb, bsel, faint = jb[keep], bsel[keep], faint[keep]
    n_item = n_parts[bsel]
    starts = np.cumsum(n_item) - n_item
    jb = np.repeat(jb, n_item)
    bsel = np.repeat(bsel, n_item)
    faint = np.repeat(faint, n_item)
    sub_k = np.arange(jb.size) - np.repeat(starts, n_item)
    n_rep = np.repeat(n_item, n_item)
    nb = node[bsel]
    e_lo, e_hi = edges[jb], edges[jb + 1]
    if faint_rows is not None:
        e_lo = np.where(faint, faint_rows[1][jb], e_lo)
        e_hi = np.where(faint, faint_rows[2][jb], e_hi)
    th_c = 0.5 * (e_lo + e_hi)
    band = e_hi - e_lo
    dth = th_c - table.theta_rad[row_all_band[jb]]
    ph_w = (p_hi[nb] - p_lo[nb]) / n_rep
    ph_c = p_lo[nb] + (sub_k + 0.5) * ph_w
    dph = ph_c - table.phi_rad[nb % n_phi]
    om = direction_from_angles(th_c, ph_c)  # the part's centre, towards the sun
    centre = dev[bsel] + grad_d[bsel, 0] * dth + grad_d[bsel, 1] * dph
    al = alpha[bsel] + grad_a[bsel, 0] * dth + grad_a[bsel, 1] * dph
    if exact is not None:
        # the part's centre exactly from the beam's path (exit_geometry); spreads stay first order
        from .exit_geometry import exit_directions

        g, ok = exact
        beam = keep_rows[bsel]
        e, valid = exit_directions(om, g[beam], table.entry_face[beam], table.exit_face[beam], table.length[beam],
                                   table.spec.refractive_index, crystal)
        use = ok[beam] & valid
        centre = np.where(use, np.arccos(np.clip(-np.einsum("bk,bk->b", om, e), -1.0, 1.0)), centre)
        al = np.where(use, position_angle(om, -e), al)
    wa = np.maximum(np.minimum(np.abs(grad_d[bsel, 0]) * band, MAX_CELL_SPREAD_RAD), d_step)
    wb = np.maximum(np.minimum(np.abs(grad_d[bsel, 1]) * ph_w, MAX_CELL_SPREAD_RAD), d_step)
    pw = np.maximum(power[bsel] + pgrad[bsel, 0] * dth + pgrad[bsel, 1] * dph, 0.0)
    # the part's own cross-section (the lattice path evaluates it exactly per orientation)
    weight = crystal.cross_section(om) * ph_w * pw / norm
    # The trapezoid U(wa) ⊗ U(wb) as four impulses of its second derivative, tents in D.
    amp = weight / (wa * wb)
    pts = np.stack([centre - 0.5 * (wa + wb), centre - 0.5 * np.abs(wa - wb), centre + 0.5 * np.abs(wa - wb),
                    centre + 0.5 * (wa + wb)], axis=1)
    x = np.clip(pts / d_step - 0.5 + pad, 0.0, rows - 2.000001)
    i0 = np.floor(x).astype(np.int64)
    f = x - i0
    amp4 = amp[:, None] * np.array([1.0, -1.0, -1.0, 1.0])[None, :]
    return jb, al, th_c, i0, f, amp4, faint


def _alpha_impulses(rows8, g8, x_alpha, n_alpha, tent=True):
    """Flat indices and weights, (n, 16) with a tent in α at ``x_alpha`` (else (n, 8) at the
    nearest bin), of parts whose 8 D-impulses (4 points × a tent in D) sit at flat row offsets
    ``rows8`` with weights ``g8`` (:func:`_d_impulses`)."""
    if not tent:
        return rows8 + (np.rint(x_alpha).astype(np.int64) % n_alpha)[:, None], g8
    a0 = np.floor(x_alpha).astype(np.int64)
    fa = (x_alpha - a0)[:, None]
    a0 %= n_alpha
    a1 = (a0 + 1) % n_alpha
    m = rows8.shape[1]
    idx = np.empty((rows8.shape[0], 2 * m), dtype=np.int64)
    w = np.empty((rows8.shape[0], 2 * m))
    np.add(rows8, a0[:, None], out=idx[:, :m])
    np.add(rows8, a1[:, None], out=idx[:, m:])
    np.multiply(g8, fa, out=w[:, m:])
    np.subtract(g8, w[:, m:], out=w[:, :m])
    return idx, w


def _faint_row_groups(row_all_band, edges, kmap, kmass):
    """Bands merged for faint beams: one part per θ row (``ConeSettings.faint_rows``).

    A row's bands merge into its first band (the representative) where that band has a kernel in
    every slot any of them has. Returns ``(emit, lo, hi, mass)``: per band whether faint parts
    are made there, the θ span they cover, and per (band, slot) the kernel mass they carry (the
    row's bands summed, the representative's kernel shape).
    """
    n = row_all_band.size
    emit = np.ones(n, dtype=bool)
    lo, hi = edges[:-1].copy(), edges[1:].copy()
    mass = np.where(kmap >= 0, kmass[np.maximum(kmap, 0)], 0.0)
    starts = np.flatnonzero(np.concatenate([[True], np.diff(row_all_band) != 0]))
    ends = np.concatenate([starts[1:], [n]])
    for a, b in zip(starts, ends):
        if b - a < 2 or not np.all((kmap[a] >= 0) | np.all(kmap[a:b] < 0, axis=0)):
            continue
        emit[a + 1:b] = False
        lo[a], hi[a] = edges[a], edges[b]
        mass[a] = mass[a:b].sum(axis=0)
    return emit, lo, hi, mass


class _AnchorMaps(dict):
    """``anchor → [impulse map, lo, hi]`` of the anchors being splatted, and the maps of
    finished anchors zeroed again for the next ones: S6's column node allocates 39 maps of 30
    MB with at most 5 alive at once, and a fresh one either faults its pages in or (a block
    glibc hands back) is zeroed whole by calloc, where only its span of rows was written.
    Every map is a prefix of a full-size block (an anchor on a coarser α grid takes a shorter
    one), so the blocks are reused whatever mix of grids the anchors have."""

    def __init__(self, full_size):
        super().__init__()
        self.full_size = full_size
        self.spare = []  # zeroed full-size blocks

    def take(self, size):
        block = self.spare.pop() if self.spare else np.zeros(self.full_size)
        return block[:size]

    def give_back(self, m):
        """``m``, zeroed again (:meth:`_PolarAccumulator.add_maps` with ``clear``), kept."""
        self.spare.append(m if m.base is None else m.base)


def _splat_groups(pending, size, impulses, kk, blends, span, factor=None):
    """Add parts' impulses of kernels ``kk`` into the anchor maps they blend: per ``(maps,
    share)`` of ``blends``, kernel k feeds map ``maps[k]`` with ``share[k]``.

    ``impulses(f, sub)`` gives the impulses (``idx``, ``w``: (n, m)) of parts ``sub`` (indices
    into ``kk``; None: all) on the α grid ``f`` times coarser than the polar grid; anchor g's
    map is on grid ``factor[g]`` (all 1 when ``factor`` is None). Each grid's impulses are
    computed once, for the parts that feed an anchor on it (a part feeds two anchors, and a
    batch's anchors mix grids: computing every part on every grid met cost 40 % of the splat).

    ``pending`` (:class:`_AnchorMaps`) ``[g] = [map, lo, hi]``: anchor g's impulses so far and
    the span of polar rows they may touch, widened to ``span`` (the rows of every part splatted
    now)."""
    groups = []
    need = {}  # grid factor → parts that feed an anchor on it
    for maps, share in blends:
        gk = maps[kk]  # non-decreasing: bands in order, anchors in band order per slot
        sk = share[kk]
        fk = None if factor is None else factor[gk]
        live = sk != 0.0
        for f in ((1,) if fk is None else np.unique(fk[live]).tolist()):
            on = live if fk is None else live & (fk == f)
            need[f] = need[f] | on if f in need else on
        groups.append((gk, sk, fk))
    made = {}
    for f, mask in need.items():
        if mask.all():
            made[f] = (*impulses(f, None), None)
        else:
            sub = np.flatnonzero(mask)
            made[f] = (*impulses(f, sub), np.cumsum(mask) - 1)  # part → its row in sub
    for gk, sk, fk in groups:
        cuts = np.flatnonzero(np.diff(gk)) + 1
        for a0, a1 in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [kk.size]])):
            sh = sk[a0:a1]
            live = np.flatnonzero(sh)
            if live.size == 0:
                continue
            g = int(gk[a0])
            f = 1 if fk is None else int(fk[a0])
            if g not in pending:
                pending[g] = [pending.take(size // f), span[0], span[1]]
            entry = pending[g]
            entry[1], entry[2] = min(entry[1], span[0]), max(entry[2], span[1])
            idx, w, pos = made[f]
            b0 = a0 if pos is None else int(pos[a0])  # the group's live parts are consecutive in sub
            # in place, cost ∝ impulses (a bincount of the whole map per group, and the sum of
            # two whole maps, cost ∝ map: 8 of S3's 26 CPU s at 1°)
            if live.size == sh.size:
                b1 = b0 + sh.size
                scatter_add(entry[0], idx[b0:b1].ravel(), (w[b0:b1] * sh[:, None]).ravel())
            else:
                pick = a0 + live if pos is None else pos[a0 + live]
                scatter_add(entry[0], idx[pick].ravel(), (w[pick] * sh[live, None]).ravel())


def _part_impulses(rows8, g8, x_alpha, n_alpha, tent, f, sub):
    """``impulses(f, sub)`` of :func:`_splat_groups` for parts whose D-impulses sit at flat row
    offsets ``rows8`` with weights ``g8`` and α at ``x_alpha`` (bins of the polar grid)."""
    if sub is not None:
        rows8, g8, x_alpha = rows8[sub], g8[sub], x_alpha[sub]
    if f == 1:
        return _alpha_impulses(rows8, g8, x_alpha, n_alpha, tent)
    return _coarse_impulses(rows8 // n_alpha, g8, x_alpha, n_alpha, f)


def _coarse_impulses(row8, g8, x_alpha, n_alpha, factor):
    """:func:`_alpha_impulses` (tents) on an α grid ``factor`` times coarser, for impulses in
    polar rows ``row8``: node j of n_α/factor at fine position j·factor + (factor − 1)/2."""
    n_c = n_alpha // factor
    return _alpha_impulses(row8 * n_c, g8, (x_alpha - 0.5 * (factor - 1)) / factor, n_c)


def _d_impulses(i0, f, amp4, n_alpha):
    """Flat row offsets and weights (n, 8) of the parts' 4 D-impulses with their tents in D:
    shared by every kernel slot a part is splatted for."""
    r0 = i0 * n_alpha
    return np.concatenate([r0, r0 + n_alpha], axis=1), np.concatenate([amp4 * (1.0 - f), amp4 * f], axis=1)


# --- the renderer --------------------------------------------------------------------------------

def render_cone(table, population, s_world, disk_diameter_rad, projection, path_filter, settings=None):
    """Phase-function map of one population by the cone integration (module docstring).

    Parameters
    ----------
    table : IncidenceTable
        Table of the population's crystal and refractive index.
    population : Population
        Its orientation must satisfy :func:`cone_supported`.
    s_world : array_like, shape (3,)
        Unit vector towards the sun, world frame.
    disk_diameter_rad : float
        The solar disk the caller convolves the map with (not applied here); with none, the
        polar bins are splatted at one-pixel spacing whatever ``settings.splat_spacing_px``.
    projection : projection object
        Where the map is wanted (render_table passes its 2× supersampled equirect).
    path_filter : sequence of str or None
        Path classes to keep (:data:`scene.PATH_CLASSES`).
    settings : ConeSettings, optional

    Returns
    -------
    density : ndarray, shape (H, W), float64
        Phase function in 1/sr at the pixel centres of ``projection`` (solar disk not applied):
        ``∫ p dΩ + forward_fraction`` = the stored beam power (≈ 1).
    forward_fraction : float
        Cross-section-weighted power of the forward beams.
    """
    polar, forward, q = cone_polar(table, population, s_world, disk_diameter_rad, path_filter, settings)
    return polar_to_projection(polar, s_world, projection, q), forward


def cone_polar(table, population, s_world, disk_diameter_rad, path_filter, settings=None):
    """:func:`render_cone` up to its polar map: ``(polar map, forward fraction, settings for
    polar_to_projection)``. The splat onto a projection is linear in the polar map, so a
    spectral render mixes its wavelengths' polar maps first and splats C of them, not L."""
    q = settings or DEFAULT_SETTINGS
    if disk_diameter_rad <= 0.0 and q.splat_spacing_px > 1.0:
        # no solar disk will smooth a sparse splat (ConeSettings.splat_spacing_px)
        q = replace(q, splat_spacing_px=1.0)
    o = population.orientation
    if not cone_supported(o):
        raise ValueError(f"cone integration does not cover orientation kind {o.kind!r}")
    polar, forward = cone_polar_map(table, o, s_world, path_filter, q)
    return polar, forward, q


#: Largest L1 difference, relative to a kernel's mass, at which two kernels count as mirror
#: images (rounding: S3's columns differ by 1e-13; at σ = 0.1° the quadrature differs by 5 %).
FOLD_RTOL = 1e-9


def _reversed_to_rounding(a, b):
    """Whether every kernel (row) of ``a`` is the reverse in α of the same row of ``b``."""
    scale = np.maximum(b.sum(axis=1), 1e-300)
    return bool(np.all(np.abs(a - b[:, ::-1]).sum(axis=1) <= FOLD_RTOL * scale))


def alpha_step_deg(orientation, q):
    """The polar grid's α step for a law, degrees (plates: :attr:`ConeSettings.plate_alpha_sigma_fraction`)."""
    if orientation.kind != "plate":
        return float(q.alpha_step_deg)
    want = q.plate_alpha_sigma_fraction * math.degrees(float(orientation.tilt_sigma_rad))
    return float(max(min(q.alpha_step_deg, want), min(q.min_plate_alpha_step_deg, q.alpha_step_deg)))


def _band_edges(table, orientation, q):
    """Edges of the θ bands over [0, π/2] (nested in the table's cells, which are halves at the ends)."""
    cell = table.d_theta_rad
    n_cells = table.theta_rad.size - 1
    if orientation.kind == "column":
        k = max(1, int(q.column_bands_per_cell))
    elif orientation.kind == "random":
        k = 1
    else:
        want = max(q.band_sigma_fraction * float(orientation.tilt_sigma_rad), math.radians(q.min_band_deg))
        k = max(2, 2 * int(math.ceil(cell / want / 2)))
    if k % 2 == 0:
        return np.linspace(0.0, 0.5 * math.pi, n_cells * k + 1)
    # Odd: cut every whole cell into k and the end halves into (k + 1) / 2.
    inner = (np.arange(n_cells - 1) + 0.5)[:, None] + np.arange(k)[None, :] / k
    h = (k + 1) // 2
    first = np.arange(h) * (0.5 / h)
    last = n_cells - 0.5 + np.arange(h) * (0.5 / h)
    return np.concatenate([first, inner.ravel(), last, [n_cells]]) * cell


def cone_polar_map(table, orientation, s_world, path_filter=None, settings=None):
    """Phase function on the sun-centred polar grid.

    Returns
    -------
    p : ndarray, shape (nD, nα)
        Density in 1/sr at bin (i, a): D ∈ [i·ΔD, (i+1)·ΔD), α ∈ [a·Δα, (a+1)·Δα), α from e1
        (towards the zenith) towards e2 = s × e1 (:func:`sun_frame`).
    forward : float
    """
    q = settings or DEFAULT_SETTINGS
    d_step = math.radians(q.d_step_deg)
    n_d = int(round(math.pi / d_step))
    d_step = math.pi / n_d
    n_alpha = int(round(360.0 / alpha_step_deg(orientation, q)))
    a_step = 2.0 * math.pi / n_alpha
    edges = _band_edges(table, orientation, q)
    hist = _cached_law_kernels(orientation, s_world, np.concatenate([edges, math.pi - edges[::-1][1:]]), a_step,
                               q.kernel_samples)
    halves = hist.shape[0]
    n_bands_dom = hist.shape[1] // 2
    # Class 0: θ = θ_d (band j); class 1: θ = π − θ_d (band n − 1 − j); per half of f̃.
    kern = np.concatenate([np.concatenate([h[:n_bands_dom], h[::-1][:n_bands_dom]]) for h in hist])
    cls_all = np.tile(np.repeat([0, 1], n_bands_dom), halves)
    band_all = np.tile(np.arange(n_bands_dom), 2 * halves)
    sign_all = np.repeat([1.0, -1.0] if halves == 2 else [0.0], 2 * n_bands_dom)
    band_centre = 0.5 * (edges[band_all] + edges[band_all + 1])
    row_all = np.clip(np.rint(band_centre / table.d_theta_rad).astype(np.int64), 0, table.theta_rad.size - 1)

    keep = _beam_mask(table, path_filter)
    # Only the rows of bands whose kernels hold mass make parts: the rest need no geometry.
    n_phi = table.phi_rad.size
    kmass = kern.sum(axis=1)
    used_rows = np.zeros(table.theta_rad.size, dtype=bool)
    used_rows[row_all[kmass > 0.0]] = True
    row_of_beam = table.node // n_phi
    keep &= used_rows[row_of_beam]
    node, dev, grad_d, alpha, grad_a = _beam_geometry(table, keep, row_of_beam)
    keep_rows = np.flatnonzero(keep)
    exact = None
    if q.exact_exits:
        from .render_table import _group_elements

        exact = _group_elements(table)  # (D6h element, known) per beam
    power = table.power[keep].astype(np.float64)
    pgrad = table.power_grad[keep].astype(np.float64)
    _, _, p_lo, p_hi = table.cell_bounds()
    crystal = HexPrism(table.spec.aspect)
    fwd_node = table.forward_power().reshape(-1, n_phi)
    # Per band: Σ over its row's cells of A·Δφ, with the cross-section A at the band's θ (the
    # measure of the band, up to the kernel's mass, which carries sin θ dθ).
    centres = 0.5 * (edges[:-1] + edges[1:])
    dphi = (p_hi - p_lo)[:n_phi]
    t, f = np.meshgrid(centres, table.phi_rad, indexing="ij")
    a_band = crystal.cross_section(direction_from_angles(t.ravel(), f.ravel())).reshape(t.shape) * dphi
    band_rows = np.clip(np.rint(centres / table.d_theta_rad).astype(np.int64), 0, table.theta_rad.size - 1)
    band_weight = a_band.sum(axis=1)
    band_fwd = (a_band * fwd_node[band_rows]).sum(axis=1)
    norm = 2.0 * float(np.sum(band_weight[band_all] * kmass))
    forward = 2.0 * float(np.sum(band_fwd[band_all] * kmass)) / norm if norm > 0 else 0.0

    # Beams grouped by θ row (node order is row-major, beams sorted by node).
    beam_row = row_of_beam[keep]
    order = np.argsort(beam_row, kind="stable")
    row_start = np.searchsorted(beam_row[order], np.arange(table.theta_rad.size + 1))
    arc = np.abs(grad_a[:, 1]) * (p_hi - p_lo)[node] * np.sin(dev)
    arc_deg = q.column_arc_target_deg if orientation.kind == "column" else q.arc_target_deg
    target = math.radians(arc_deg) * np.where(power < q.faint_power, q.faint_arc_factor, 1.0)
    n_parts = np.clip(np.ceil(arc / target), 1, q.max_phi_parts).astype(np.int64)
    parts_in_row = np.bincount(beam_row, weights=n_parts, minlength=table.theta_rad.size)

    # Split kernels by quadrature are mirror images (half 1 = half 0 reversed in α): a half-1 part
    # at α is the mirror of a half-0-kernel part at −α, and the map is added to its mirror at the
    # end, so half-1 parts go into half 0's maps at −α (the tent's weights mirror exactly) and
    # half 1 needs no kernels of its own: half the anchors and FFTs.
    mirror = halves == 2 and np.array_equal(hist[1], hist[0][:, ::-1])
    # A column's axis has no sign (f̃(π − θ, β + π) = f̃(θ, β)) and β₀(π − θ) = π − β₀(θ), so
    # class 1's half-0 kernels are class 0's reversed (half 1's equal to them): where the
    # quadrature gives that to rounding (not at σ ≈ 0.1°, whose peaks span a bin or two), every
    # slot's parts go into class 0's half-0 maps, at −α for the reversed ones: half the anchors.
    fold = mirror and _reversed_to_rounding(kern[n_bands_dom:2 * n_bands_dom], kern[:n_bands_dom])
    planned = kern[:n_bands_dom] if fold else kern[:2 * n_bands_dom] if mirror else kern
    # Per slot v = class + 2·half: the kernel slot whose maps take its parts, and whether they go
    # in as mirror images (at −α): a half-1 kernel is its half 0's reverse (mirror); folded, class
    # 1's half-0 kernel is class 0's reverse and its half-1 kernel equals class 0's. Folded, the
    # slots pair up on the circle: slot 3 at α_b + π − β₀(π − θ) = α_b + β₀(θ) is slot 0, and slot
    # 2 at −(α_b − β₀) is slot 1 at −(α_b + π + β₀(π − θ)) (mod 2π; β₀(π − θ) = π − β₀(θ)): a
    # column's axis has no sign, so class 1's orientations are class 0's. Slots 0 and 1 are
    # splatted once each at twice the weight (``twins``): half the impulses.
    twins = 1.0
    if fold:
        route = ((0, False), (0, True))
        twins = 2.0
    elif mirror:
        route = ((0, False), (1, False), (0, True), (1, True))
    else:
        route = tuple((v, False) for v in range(2 * halves))
    tol = q.column_kernel_tol if orientation.kind == "column" else q.kernel_tol
    (src, shift, lo_map, hi_map, lam, shapes, kmass_live), factor = _cached_plan(
        planned, halves == 1, tol, q.alpha_band_tol, q.max_alpha_decimation)
    decimated = bool(np.any(factor > 1))

    # Rows beyond D = 0 and π wide enough for every part's trapezoid (folded back at the end).
    spread = np.minimum(np.abs(grad_d[:, 0]) * table.d_theta_rad + np.abs(grad_d[:, 1]) * table.d_phi_rad,
                        2.0 * MAX_CELL_SPREAD_RAD)
    reach = max(0.0, float(np.max(spread - dev, initial=0.0)), float(np.max(dev + spread, initial=0.0)) - math.pi)
    pad = int(math.ceil(reach / d_step)) + 4
    accum = _PolarAccumulator(n_d, n_alpha, pad)
    geo = (node, dev, grad_d, alpha, grad_a, power, pgrad, order, row_start, n_parts)
    # Kernels by (band, slot): slot = class + 2·half. Parts are made per band and shared.
    n_slots = 2 * halves
    half_index = np.where(sign_all < 0.0, 1, 0)
    slot_all = cls_all + 2 * half_index
    kmap = np.full((n_bands_dom, n_slots), -1, dtype=np.int64)
    kmap[band_all[src], slot_all[src]] = np.arange(src.size)
    row_all_band = np.clip(np.rint(0.5 * (edges[:-1] + edges[1:]) / table.d_theta_rad).astype(np.int64), 0,
                           table.theta_rad.size - 1)
    live_bands = np.unique(band_all[src])
    # The last band that feeds each anchor's map: after it the map is convolved and dropped.
    last_use = np.full(shapes.shape[0], -1, dtype=np.int64)
    np.maximum.at(last_use, lo_map, band_all[src])
    np.maximum.at(last_use, hi_map, band_all[src])
    bcount = parts_in_row[row_all_band[live_bands]]
    chunk = (np.cumsum(bcount) - bcount) // PARTS_PER_CHUNK
    faint_rows = _faint_row_groups(row_all_band, edges, kmap, kmass_live) if orientation.kind in q.faint_rows else None
    blends = ((lo_map, 1.0 - lam), (hi_map, lam))
    nearest = ((np.where(lam < 0.5, lo_map, hi_map), np.ones_like(lam)),)
    size = accum.rows * n_alpha
    pending = _AnchorMaps(size)  # anchor → [its impulse map so far, row span]
    for bands in np.split(live_bands, np.flatnonzero(np.diff(chunk)) + 1):
        if bands.size == 0:
            continue
        jb, al, th_c, i0, f, amp4, faint = _band_parts(table, geo, bands, row_all_band, edges, p_lo, p_hi, crystal,
                                                       norm, d_step, pad, accum.rows, exact, keep_rows, q.faint_power,
                                                       faint_rows)
        rows8, g8 = _d_impulses(i0, f, amp4, n_alpha)
        span = (int(i0.min(initial=accum.rows)), int(i0.max(initial=-2)) + 2)  # rows i0 and i0 + 1
        if halves == 2:
            # split kernels are measured from their peak ±β₀(θ), θ = the band's angle to s
            peak = {cls: column_peak_rad(math.pi - th_c if cls else th_c, s_world) for cls in (0, 1)}
        # Per (kernel slot, faint or not): the parts with a kernel there, their kernels, and
        # their D-impulses weighted by the kernel mass; slots sharing a kernel slot (the
        # folds) share them.
        picked = {}
        for v in range(len(route)):
            kslot, negate = route[v]
            cls, sign = v % 2, (0.0 if halves == 1 else (1.0 if v < 2 else -1.0))
            for dim, tent in ((False, q.alpha_tent), (True, q.alpha_tent and q.faint_alpha_tent)):
                if (kslot, dim) not in picked:
                    k = kmap[jb, kslot]
                    sel = np.flatnonzero((k >= 0) & (faint == dim))
                    kk = k[sel]
                    mass_k = faint_rows[3][jb[sel], kslot] if dim and faint_rows is not None else kmass_live[kk]
                    picked[kslot, dim] = (sel, kk, rows8[sel], g8[sel] * (twins * mass_k)[:, None])
                sel, kk, rows_sel, g_sel = picked[kslot, dim]
                if sel.size == 0:
                    continue
                a_v = al[sel] + cls * math.pi
                if sign != 0.0:
                    a_v = a_v + sign * peak[cls][sel]
                if negate:
                    a_v = -a_v
                x_alpha = a_v / a_step + shift[kk]
                impulses = functools.partial(_part_impulses, rows_sel, g_sel, x_alpha, n_alpha, tent)
                _splat_groups(pending, size, impulses, kk, nearest if (dim and q.faint_nearest_anchor) else blends,
                              span, factor if decimated else None)
        done = int(bands[-1])
        ended = [g for g in pending if last_use[g] <= done]
        if ended:
            maps = [pending.pop(g) for g in ended]
            accum.add_maps([(m, shapes[g], lo, hi, int(factor[g])) for g, (m, lo, hi) in zip(ended, maps)], clear=True)
            for m, _, _ in maps:
                pending.give_back(m)
    accum.add_maps([(m, shapes[g], lo, hi, int(factor[g])) for g, (m, lo, hi) in sorted(pending.items())])
    mass = accum.masses(d_step)
    mass = mass + mass[:, ::-1]  # the mirrored images (f̃ is symmetric in β)
    return mass / _polar_bin_solid_angles(n_d, n_alpha), forward


def polar_to_projection(p, s_world, projection, settings=None):
    """Pixel means of a polar (D, α) density on ``projection``, conserving its power.

    Every polar bin's power is splatted bilinearly (``render_table._SplatBuffer``, the lattice
    path's own splat) at points spread over the bin, as many along α as its arc needs to stay
    within a pixel (a point sample of a narrow arc, or of the delta of a σ = 0 law, would
    miss or double its power); the accumulated power over each pixel's solid angle is 1/sr.
    The points' directions come from per-row and per-column tables (D and α separate), in
    float32 as on the lattice path (rounding ~1e-7 rad, far below a pixel); the points go in
    tile order (:func:`_tiled_nonzero`).
    """
    return polar_to_buffers(np.asarray(p)[None], s_world, projection, settings)[0].density()


def polar_to_buffers(p, s_world, projection, settings=None, buffers=None):
    """:func:`polar_to_projection` of C polar maps ``p`` (C, nD, nα) at once, as C splat buffers
    (``render_table._SplatBuffer``; ``.density()`` gives each map): the points and their pixels
    are computed once for all (the three colour channels of S6's columns on the 3× grid, densities
    included: 2.35 → 1.35–1.44 CPU-s, the same maps). ``buffers``: C empty buffers on
    ``projection`` to splat into (render_table allocates them on its own thread and runs this
    on a worker)."""
    from .render_table import _SplatBuffer

    p = np.asarray(p)
    n_c, n_d, n_alpha = p.shape
    d_step = math.pi / n_d
    a_step = 2.0 * math.pi / n_alpha
    s, e1, e2 = sun_frame(s_world)
    omega = _polar_bin_solid_angles(n_d, n_alpha)
    mass = p * omega[None]
    q = settings or DEFAULT_SETTINGS
    pixel = math.sqrt(projection.median_solid_angle()) * q.splat_spacing_px
    d_centre = (np.arange(n_d) + 0.5) * d_step
    k_d = max(1, int(math.ceil(d_step / pixel)))
    k_a = np.maximum(1, np.ceil(np.sin(d_centre) * a_step / pixel)).astype(np.int64)
    # D of every row's k_d points: cos and sin per (row, point), float32
    dd = (np.arange(n_d)[:, None] + ((np.arange(k_d) + 0.5) / k_d)[None, :]) * d_step
    cos_d, sin_d = np.cos(dd).astype(np.float32), np.sin(dd).astype(np.float32)
    s32 = s.astype(np.float32)
    if buffers is None:
        buffers = [_SplatBuffer(projection) for _ in range(n_c)]
    elif len(buffers) != n_c:
        raise ValueError(f"polar_to_buffers: {len(buffers)} buffers for {n_c} maps")
    any_mass = mass[0] if n_c == 1 else np.any(mass != 0.0, axis=0)
    for k in np.unique(k_a):
        rows = np.nonzero(k_a == k)[0]
        i, a = _tiled_nonzero(any_mass[rows])
        if i.size == 0:
            continue
        # the unit vector ⊥ s at every column's k points: (nα, k, 3)
        aa = (np.arange(n_alpha)[:, None] + ((np.arange(k) + 0.5) / k)[None, :]) * a_step
        u = (np.cos(aa)[..., None] * e1 + np.sin(aa)[..., None] * e2).astype(np.float32)
        r = rows[i]
        c, sd, ua = cos_d[r][:, :, None], sin_d[r][:, :, None], u[a][:, None, :, :]
        comps = [(c * s32[j] + sd * ua[..., j]).ravel() for j in range(3)]
        ws = [mass[ch, r, a] / (k * k_d) for ch in range(n_c)]
        if k * k_d > 1:
            ws = [np.repeat(w, k * k_d) for w in ws]
        buffers[0].add_components(*comps, ws[0], more=tuple(zip(buffers[1:], ws[1:])))
    return buffers


def polar_lookup(p, s_world, d):
    """Bilinear point values of a polar (D, α) density at unit directions ``d`` (N, 3), 1/sr."""
    n_d, n_alpha = p.shape
    s, e1, e2 = sun_frame(s_world)
    d = np.asarray(d, dtype=float)
    x = np.clip(np.arccos(np.clip(d @ s, -1.0, 1.0)) / (math.pi / n_d) - 0.5, 0.0, n_d - 1.0)
    i0 = np.minimum(np.floor(x).astype(np.int64), n_d - 2)
    f = x - i0
    y = np.mod(np.arctan2(d @ e2, d @ e1), 2.0 * math.pi) / (2.0 * math.pi / n_alpha) - 0.5
    a0 = np.floor(y).astype(np.int64)
    g = y - a0
    a0 %= n_alpha
    a1 = (a0 + 1) % n_alpha
    return ((1 - f) * ((1 - g) * p[i0, a0] + g * p[i0, a1]) + f * ((1 - g) * p[i0 + 1, a0] + g * p[i0 + 1, a1]))


def _polar_bin_solid_angles(n_d, n_alpha):
    e = np.linspace(0.0, math.pi, n_d + 1)
    return (np.cos(e[:-1]) - np.cos(e[1:]))[:, None] * (2.0 * math.pi / n_alpha)


#: Polar tile (rows × columns) whose bins are splatted together: the pixels they touch stay in
#: the core's cache (S3 at 0.5°, 2.6 M bins onto 2880 × 1440: 0.25 → 0.15 s for the scatter).
SPLAT_TILE = (20, 16)


def _tiled_nonzero(m, tile=SPLAT_TILE):
    """``np.nonzero(m)`` of a 2-D array, ordered tile by tile (``tile`` rows × columns); a map mixed
    with colour weights may hold negative bins, which count (a mono map's masses are ≥ 0)."""
    td, ta = tile
    h, w = m.shape
    hp, wp = -(-h // td) * td, -(-w // ta) * ta
    if (hp, wp) != (h, w):
        padded = np.zeros((hp, wp))
        padded[:h, :w] = m
        m = padded
    big_i, big_a, i, a = np.nonzero(m.reshape(hp // td, td, wp // ta, ta).transpose(0, 2, 1, 3) != 0.0)
    return big_i * td + i, big_a * ta + a
