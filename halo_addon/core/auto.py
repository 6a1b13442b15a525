"""``auto`` quality: model no more than the camera will show (DESIGN §3).

From what the camera sees — its angular pixel size and the part of the sky in its view — and a
tolerance on the relative L1 error, choose the equirect map size, the incidence-table cell, the
number of lattice orientations, the wavelengths and the ray-path classes of a bake:

map resolution
    The halo is blurred by the solar disk (0.53°), so map pixels finer than half the disk add
    little (the shader interpolates between them); coarser than the camera's pixel would blur
    what it shows. The map pixel is the camera pixel, clamped to [disk/2, 1°], and the width a
    multiple of 4 (the baked sun, at azimuth 0, then sits on a pixel edge). Measured limits
    (``python -m halo_addon.bench auto``): a map looked up bilinearly blurs sharp oriented
    halos by about a pixel, so S2's plates (σ 1°) in a 64-px 100° thumbnail differ by 28% on a
    1° map and 7% on a 0.5° one from a 0.125° map, and by 8–10% on 0.25° in HD views; random
    crystals by 3–10%. Sharp halos need map pixels finer than this rule gives.
orientations
    The lattice noise of the ``table`` method falls as N^−½ and, per map pixel, as the pixel's
    linear size: ``N = N_REF · (E_REF / tol)² · (P_REF / pixel)²``. Without a scene the
    reference point is the S2 plates' whole sky at the standard metric (E_REF at N_REF
    orientations, 0.25° pixels). Given the scene, the noise is measured in the camera's view
    instead (:func:`lattice_noise`: two pairs of independently scrambled lattices on a half-size
    equirect map), since it varies tenfold between views: faint light (e.g. plates' anthelic region, beams the
    renderer strides) is far noisier than the sundogs; it is carried to N orientations as
    N^−``LATTICE_EXPONENT`` (random sampling's rate, the slowest measured; the lattice falls
    faster on smooth light), and from the probe's pixel to the map's as the pixel's
    linear size. (A camera pixel wider than the map's averages the noise down, but a wide
    pinhole's pixels shrink off-axis as cos² — a 100° thumbnail's by 2.4× at the corners — so no
    credit is taken: S3 in a 64-px thumbnail was 2× noisier than predicted with it.) A spectral bake's RGB noise is :func:`spectral_noise_factor` times
    one index's, each index getting its share of the lattice. Colour and lattice share the
    tolerance the paths leave, in the cheapest split.
wavelengths
    Dispersion spreads the 22° halo's edge over ~1° (400–700 nm); at a map pixel comparable to
    that, colour needs fewer bands. ``WAVELENGTH_ERROR`` holds the measured L1 colour error of a
    dispersive 22° ring edge against 64 wavelengths (spectrum.ring_edge_colour_error); the
    smallest count within the tolerance is taken, scaled by how much of the edge one pixel
    resolves. Given the scene, the table is scaled by how colourful the camera's view really is
    (:func:`probe_view`): its one-wavelength error against the edge model's, and a view whose
    one-wavelength error is within the tolerance is baked with one wavelength.
paths
    The error of leaving out light is exact to state: every path class adds a non-negative map,
    so the relative L1 error of dropping a set of classes is their share of the light inside
    the camera's view (outside 2° around the sun, DESIGN §4). :func:`probe_view` measures each
    class's share there with a coarse render of the view (the scene's populations at its sun,
    the plan's table); the classes are dropped smallest first while their summed share stays
    within ``PATH_FRACTION`` of the tolerance, and the lattice gets what is left.
sky region
    The bake is full-sphere (the shader rotates it with the sun's azimuth, so every direction
    may come into view); the camera's view decides the resolution above and, given its
    direction in the bake's frame (sun at azimuth 0), which light counts for dropping paths
    and wavelengths. A camera without a direction, or wider than a pinhole can be, sees the
    whole sphere.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
import time

import numpy as np

from .conventions import sun_direction
from .scene import PATH_CLASSES

#: Reference lattice error: S2 plates at the standard metric (0.25° pixels), table method (mirror
#: symmetry, 2× splat grid), against 2^21 orientations: 1.14% at 2^17, 0.47% at 2^19.
E_REF = 0.0114
N_REF = 1 << 17
P_REF_DEG = 0.25
#: Lattice noise falls as N^-β with β from random sampling's 1/2 to about 1 where the lattice
#: integrates smooth light: measured S2 plates 0.64–0.74, S3 columns 0.47–0.95, S4 Parry
#: columns 0.5 in a 100° view and 1.06 / 0.84 on the 22° ring / anthelic view (2^15 → 2^19
#: against 2^22). The ratio of two probe errors was too noisy to measure β per view (plates'
#: sundog view: one replicate pair's error varied 0.5–1.0% at 2^15), so the plan takes the
#: slowest, 1/2: it may give a view more orientations than it needs, never fewer.
LATTICE_EXPONENT = 0.5
#: Below the probe's own count the noise is carried up as N^-1 instead (the fastest fall
#: measured): S2 plates in a 100° view read 6.0% at 2^14 against the 5% that √2 × the probe's
#: 2^15 noise promised.
LATTICE_EXPONENT_BELOW = 1.0
#: Verified bakes (:func:`render_verified`): the trial lattice is sized with this exponent, the
#: middle of the measured rates (0.47–1.06 above), and checked by two replicates before use.
VERIFY_EXPONENT = 0.75
#: A trial pays only when it is well below the plan's count (it costs two renders, and a
#: failed one is followed by the plan's own): at most this fraction of the plan's orientations.
VERIFY_MAX_FRACTION = 0.25
#: Orientations per replicate of the noise probe: render_table gives each index at least
#: MIN_ORIENTATIONS_PER_INDEX (2^15). (At 2^14 the difference under-read S3's noise by half:
#: too few samples per pixel.)
NOISE_PROBE_ORIENTATIONS = 1 << 15
#: Independently scrambled replicates of the noise probe, taken in disjoint pairs: one pair's
#: difference is a few coherent modes (a sundog a little too bright in both), so it varied by
#: 2× between pairs in the view above; two pairs halve that spread.
NOISE_PROBE_COPIES = 4
#: Measured colour error (L1, relative) of a dispersive 22° halo edge against 64 wavelengths
#: (halo_addon.core.spectrum.ring_edge_colour_error, 0.01° bins with the solar disk).
WAVELENGTH_ERROR = {4: 0.072, 8: 0.024, 12: 0.0083, 16: 0.0045, 24: 0.0021, 32: 0.0010}
#: Bounds on the choices.
MIN_ORIENTATIONS = 1 << 14
MAX_ORIENTATIONS = 1 << 22
MAX_MAP_PIXEL_DEG = 1.0
#: Angular width over which dispersion spreads the 22° halo's inner edge (400 → 700 nm).
DISPERSION_WIDTH_DEG = 0.95
#: Share of the tolerance that dropped path classes may take (the lattice noise and the colour
#: error take the rest; errors of the three add at most linearly).
PATH_FRACTION = 0.25
#: The view probe: lattice orientations per class and index (the shares are integrals over the
#: whole view, so lattice noise averages out: a share of 4.9% for columns in a 100° view agrees
#: with a 384-px render at 2^15 to 10%, tests/test_auto.py).
PROBE_ORIENTATIONS = 1 << 14
#: Probe pixel (pinhole views), degrees: the map's own floor (half the solar disk), so the colour
#: of a dispersive edge is seen as sharp as the bake will show it.
PROBE_PIXEL_DEG = 0.25
#: Probe image width bounds, pixels (a 100° view gets 256 px, 0.39°; a 5° telephoto 20 px).
PROBE_MIN_WIDTH = 16
PROBE_MAX_WIDTH = 256
#: Whole-sphere probe (panoramic camera, or no direction): 0.5° equirect pixels.
PROBE_SPHERE_SIZE = (720, 360)
#: Widest pinhole view; wider fields of view are probed over the whole sphere.
PINHOLE_MAX_FOV_RAD = math.radians(170.0)
#: Light within this angle of the sun does not count (DESIGN §4: the metric excludes it).
SUN_EXCLUDE_RAD = math.radians(2.0)
#: Wavelengths (nm) of the colour probe: the centres of two equal bands of the index range, where
#: n(λ) is close to linear; the map's rate of change with n is measured between them.
COLOUR_PROBE_COUNT = 2
#: Wavelengths over which the linear one-wavelength error model is summed.
COLOUR_MODEL_COUNT = 64


@dataclass(frozen=True)
class CameraView:
    """What a camera sees: horizontal field of view, image size, and where it looks.

    Attributes
    ----------
    fov_rad : float
        Horizontal field of view, radians (2π for a panoramic camera).
    width_px, height_px : int
        Image size, pixels.
    look_dir : tuple of 3 float or None
        Viewing direction of the image centre in the bake's frame (world frame with the sun at
        the scene's azimuth); None: every direction may come into view.
    up : tuple of 3 float
        World vector that appears upwards in the image.
    """

    fov_rad: float
    width_px: int
    height_px: int
    look_dir: tuple | None = None
    up: tuple = (0.0, 0.0, 1.0)

    @property
    def pixel_deg(self):
        return math.degrees(self.fov_rad) / max(self.width_px, 1)

    def projection(self, max_width=None):
        """The camera's pinhole view (``max_width`` caps its width, aspect kept), or None.

        None when the camera has no direction or a field of view of ``PINHOLE_MAX_FOV_RAD`` or
        more (it may see the whole sphere).
        """
        from .projection import PinholeProjection

        if self.look_dir is None or not self.fov_rad < PINHOLE_MAX_FOV_RAD:
            return None
        width = int(self.width_px if max_width is None else min(self.width_px, max_width))
        height = max(1, int(round(width * self.height_px / max(self.width_px, 1))))
        look = np.asarray(self.look_dir, dtype=float)
        up = np.asarray(self.up, dtype=float)
        if np.linalg.norm(np.cross(look, up)) < 1e-6 * np.linalg.norm(look) * np.linalg.norm(up):
            up = np.array([0.0, 1.0, 0.0])  # looking straight up or down: any up will do
        return PinholeProjection(look, up, self.fov_rad, width, height)


@dataclass(frozen=True)
class AutoPlan:
    """The settings ``auto`` chose, with the reasons in numbers."""

    map_width: int
    map_height: int
    map_pixel_deg: float
    table_resolution_deg: float
    orientations: int
    wavelength_count: int
    tolerance: float
    predicted_lattice_error: float
    predicted_colour_error: float
    path_filter: tuple[str, ...] | None = None
    predicted_path_error: float = 0.0
    class_shares: tuple[tuple[str, float], ...] = ()
    probe_seconds: float = 0.0
    #: Orientations of the verified bake's trial (:func:`render_verified`), None: bake as planned.
    trial_orientations: int | None = None
    #: The share of the tolerance the lattice noise may take (what the trial is checked against).
    lattice_budget: float = 0.0


@dataclass(frozen=True)
class ViewProbe:
    """What a coarse render of the camera's view measured (:func:`probe_view`).

    Attributes
    ----------
    class_shares : tuple of (str, float)
        Each path class of :data:`scene.PATH_CLASSES` with its share of the light in the view
        (outside ``SUN_EXCLUDE_RAD`` of the sun); the shares sum to 1 (all 0 if the view is dark).
    lattice_error : float or None
        Relative L1 lattice noise of an equirect map in the view at ``orientations`` and
        ``pixel_deg`` (:func:`lattice_noise`); None when every population is ``random``.
    orientations : int
        Lattice orientations ``lattice_error`` stands for (``NOISE_PROBE_ORIENTATIONS``).
    pixel_deg : float
        The pixel ``lattice_error`` stands for (the noise map's), degrees.
    colour_rate : tuple of (str, float)
        Per class, ``‖∂m_c/∂n‖₁ / ‖m‖₁``: the relative L1 rate of change of the class's map with
        the refractive index (per unit n), measured between the colour probe's two wavelengths;
        empty for a monochrome scene.
    seconds : float
        Wall time of the probe.
    """

    class_shares: tuple[tuple[str, float], ...]
    lattice_error: float | None
    orientations: int
    pixel_deg: float
    colour_rate: tuple[tuple[str, float], ...]
    seconds: float

    def share(self, names):
        """Summed share of the classes ``names``."""
        return float(sum(v for k, v in self.class_shares if k in names))

    def one_wavelength_error(self, kept):
        """Predicted relative L1 error of one wavelength against the full spectrum, classes ``kept``.

        Linear in n (see :func:`one_wavelength_coefficient`): ``C · Σ_kept ‖∂m_c/∂n‖ / ‖m‖``.
        """
        rate = sum(v for k, v in self.colour_rate if k in kept)
        return one_wavelength_coefficient() * rate


def one_wavelength_coefficient(count=COLOUR_MODEL_COUNT):
    """``C`` of the one-wavelength error model, dimensionless per unit n.

    Notes
    -----
    A bake with one wavelength (λ₁, index n₁) shows the grey map ``m(n₁)``; the spectrum gives
    ``Σ_i w_i m(n_i)`` with the white-balanced RGB weights ``w_i`` (Σ_i w_i = 1 per channel).
    With ``m`` linear in n, the error in channel k is ``∂m/∂n · Σ_i w_ik (n_i − n₁)``, so the
    relative L1 error over the three channels (the reference sums to 3‖m‖) is
    ``‖∂m/∂n‖ · C`` with ``C = Σ_k |Σ_i w_ik (n_i − n₁)| / 3``. An edge shifted by more than its
    width changes the L1 less than linearly, so the model errs on the safe side there.
    """
    from .ice import refractive_index_Warren2008
    from .spectrum import spectral_rgb_weights, spread_wavelengths_nm

    lam = spread_wavelengths_nm(count)
    w = np.asarray(spectral_rgb_weights(lam), dtype=float)
    n = refractive_index_Warren2008(lam)
    n1 = float(refractive_index_Warren2008(spread_wavelengths_nm(1))[0])
    return float(np.abs(w.T @ (n - n1)).sum() / 3.0)


def view_weights(projection, sun_dir):
    """Pixel solid angles (H, W) in sr, 0 within ``SUN_EXCLUDE_RAD`` of the sun (DESIGN §4)."""
    omega = projection.solid_angles()
    d = projection.pixel_directions()
    near = (d @ np.asarray(sun_dir, dtype=float)) > math.cos(SUN_EXCLUDE_RAD)
    return np.where(near, 0.0, omega)


def probe_projection(camera):
    """The probe's view: the camera's pinhole at ~``PROBE_PIXEL_DEG``, else the whole sphere."""
    from .projection import EquirectProjection

    width = int(np.clip(math.ceil(math.degrees(camera.fov_rad) / PROBE_PIXEL_DEG), PROBE_MIN_WIDTH, PROBE_MAX_WIDTH))
    view = camera.projection(max_width=width)
    return view if view is not None else EquirectProjection(*PROBE_SPHERE_SIZE)


def probe_view(scene, camera, table_resolution_deg=1.0, cache=None, orientations=PROBE_ORIENTATIONS, map_width=720):
    """Measure each path class's share of the light in ``camera``'s view, and its colour.

    Parameters
    ----------
    scene : Scene
        The scene to bake (its populations, sun, optics; its own ``path_filter`` is ignored).
    camera : CameraView
        In the scene's frame.
    table_resolution_deg : float
        Table cell of the probe renders (the bake's, so the tables are shared).
    cache : TableCache, optional
    orientations : int
        Lattice orientations per class render.
    map_width : int
        Width of the equirect map the bake will make (the lattice noise is measured at half).

    Returns
    -------
    ViewProbe

    Notes
    -----
    Monochrome scenes: one ``table`` render per class at the scene's index. Spectral scenes:
    per class, renders at the two wavelengths of ``COLOUR_PROBE_COUNT`` bands (each its own
    call, so both use the same lattice points and their difference is dispersion, not lattice
    noise); the share is their mean, and ``‖m_c(n_b) − m_c(n_a)‖ / (n_b − n_a)`` over the
    view's total the class's colour rate. Lattice noise (oriented populations): :func:`lattice_noise`.
    """
    from .ice import refractive_index_Warren2008
    from .projection import EquirectProjection
    from .render_table import TableQuality, render_table
    from .spectrum import spread_wavelengths_nm

    t0 = time.perf_counter()
    view = probe_projection(camera)
    sun = scene.sun
    omega = view_weights(view, sun_direction(sun.elevation_rad, sun.azimuth_rad))
    if scene.optics.spectral:
        n_values = [float(n) for n in refractive_index_Warren2008(spread_wavelengths_nm(COLOUR_PROBE_COUNT))]
    else:
        n_values = [float(scene.optics.refractive_index)]
    quality = TableQuality("probe", float(table_resolution_deg), int(orientations))
    names = tuple(scene.path_filter or PATH_CLASSES)
    maps = {}
    for name in names:
        only = replace(scene, path_filter=(name,))
        maps[name] = [np.asarray(render_table(only, view, [n], quality=quality, cache=cache).maps[0], dtype=np.float64)
                      for n in n_values]
    power = {name: np.array([float(np.sum(m * omega)) for m in ms]) for name, ms in maps.items()}
    total = sum(power.values())  # per index
    mean_total = float(np.mean(total))
    if mean_total > 0.0:
        shares = tuple((name, float(np.mean(power[name] / np.where(total > 0, total, 1.0)))) for name in names)
    else:
        shares = tuple((name, 0.0) for name in names)
    lattice_error, probe_pixel = None, 0.0
    if any(p.orientation.kind != "random" for p in scene.populations) and mean_total > 0.0:
        noise_quality = TableQuality("probe", float(table_resolution_deg), NOISE_PROBE_COPIES * NOISE_PROBE_ORIENTATIONS)
        lattice_error, probe_pixel = lattice_noise(scene, camera, map_width, n_values[0], noise_quality, cache,
                                                   copies=NOISE_PROBE_COPIES)
    rates = ()
    if len(n_values) == 2 and mean_total > 0.0:
        dn = n_values[0] - n_values[1]  # short wavelength first: larger n
        rates = tuple((name, float(np.sum(np.abs(maps[name][0] - maps[name][1]) * omega)) / (abs(dn) * mean_total))
                      for name in PATH_CLASSES)
    return ViewProbe(shares, lattice_error, NOISE_PROBE_ORIENTATIONS, probe_pixel, rates, time.perf_counter() - t0)


def lattice_noise(scene, camera, map_width, n, quality, cache=None, copies=2):
    """Lattice noise of an equirect bake as the camera sees it, measured on a half-size map.

    ``copies`` (even) maps of ``scene`` at index ``n`` on independently scrambled lattices (one
    ``render_table`` call each, lattice offsets ``quality.lattice_offset + i``:
    ``quality.orientations / copies`` each) on an equirect of half ``map_width`` (at least
    180 wide), looked at through the camera (:meth:`PinholeProjection.resample`, pixels no
    wider than half a map pixel unless the camera's are) or over the whole sphere, in disjoint
    pairs: ``E = mean over pairs of Σ |m₂ − m₁| Ω / Σ m₁ Ω``, outside ``SUN_EXCLUDE_RAD`` of the
    sun. Not divided by √2: two independent replicates differ by √2 times their error where the
    pixel noise is Gaussian, but by about their error where pixels see few samples or the error
    is a few coherent modes (plates' sundog view: pairs read 0.5–1.0% undivided, single maps'
    errors were 0.5–1.1%) — the estimate errs on the safe side. Equirect, like the bake: the
    solar disk is convolved exactly (a pinhole render jitters the sun instead, which adds noise
    the bake does not have).

    Returns
    -------
    error : float
        Relative L1 noise of one map at ``quality.orientations / copies``.
    pixel_deg : float
        The pixel it stands for: the probe map's, degrees.
    """
    from .projection import EquirectProjection
    from .render_table import render_table

    if copies < 2 or copies % 2:
        raise ValueError(f"copies must be even and ≥ 2, got {copies!r}")
    width = max(180, 4 * math.ceil(map_width / 8))
    pixel = 360.0 / width
    sphere = EquirectProjection(width, width // 2)
    per_copy = replace(quality, orientations=max(1, quality.orientations // copies))
    maps = [np.asarray(render_table(scene, sphere, [n], cache=cache,
                                    quality=replace(per_copy, lattice_offset=quality.lattice_offset + i)).maps[0],
                       dtype=np.float64) for i in range(copies)]
    sun = sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)
    errors = [view_difference(first, second, camera, sun) for first, second in zip(maps[0::2], maps[1::2])]
    return float(np.mean(errors)), pixel


def choose_paths(probe, budget):
    """Path classes to keep: drop the smallest shares while their sum stays within ``budget``.

    Returns
    -------
    path_filter : tuple of str or None
        The classes kept, in :data:`scene.PATH_CLASSES` order (None when that is all of them).
    dropped_share : float
        Summed share of the dropped classes (the relative L1 error of dropping them).
    """
    dropped, spent = [], 0.0
    for name, share in sorted(probe.class_shares, key=lambda kv: kv[1]):
        if spent + share > budget or len(dropped) == len(probe.class_shares) - 1:
            break
        dropped.append(name)
        spent += share
    kept = tuple(n for n in PATH_CLASSES if n in dict(probe.class_shares) and n not in dropped)
    return (None if kept == PATH_CLASSES else kept), float(spent)


def colour_errors(pixel, one_wavelength_error=None):
    """Predicted colour error (relative L1) of each candidate wavelength count: ``{count: error}``.

    Without a probe, the counts of ``WAVELENGTH_ERROR`` with the edge model's errors scaled by
    how much of the edge one map pixel resolves; with the view's one-wavelength error, also
    count 1 at that error, and the model scaled by the view's colour against the edge's.
    """
    # A pixel as wide as the dispersion band leaves only ~pixel/width of the edge's colour.
    resolved = min(1.0, DISPERSION_WIDTH_DEG / pixel)
    chroma, errors = 1.0, {}
    if one_wavelength_error is not None:
        from .spectrum import ring_edge_colour_error

        errors[1] = float(one_wavelength_error)
        # The edge model's own one-wavelength error is the worst case the table stands for.
        chroma = min(1.0, one_wavelength_error / ring_edge_colour_error([1])[1]["l1"])
    for c in sorted(WAVELENGTH_ERROR):
        errors[c] = float(WAVELENGTH_ERROR[c] * resolved * chroma)
    return errors


def _wavelength_choice(pixel, tolerance, one_wavelength_error=None):
    """``(count, predicted colour error)``: fewest wavelengths within ``tolerance`` (else the most)."""
    errors = colour_errors(pixel, one_wavelength_error)
    for c in sorted(errors):
        if errors[c] <= tolerance:
            return c, errors[c]
    return max(errors), errors[max(errors)]


def spectral_noise_factor(count):
    """Lattice noise of an RGB map over that of one index map, at equal orientations per index.

    The model of independent lattices per wavelength: channel k's noise is ``sqrt(Σ_i w_ik²)``
    times one map's; the mean over R, G, B: 1.06 at 4 wavelengths, 0.63 at 16, 0.45 at 32
    (equal positive weights would give 1/sqrt(count); the colour-matching weights' negative
    lobes make it larger). The wavelengths now share one lattice (each its bin of a wavelength
    coordinate), which measured about the same: on S6 (2° tables, standard metric, replicate
    differences, 2026-12-15) 2.33% at 2^20 where separate lattices per wavelength gave 2.43%.
    With the probe's N^−½ this predicts S6 at 2^20 as ≈ 2.8% (measured 2.35%); the spectral
    noise falls slowly (3.49% at 2^18: as N^−0.29, faint light in sparse pixels), so near the
    2^22 cap the prediction may read about 10% low. Since 2026-12-24 wavelength l takes the share
    s_l of the lattice by its colour weight (``render_table.lattice_wavelength_edges``), so
    channel k's noise is ``sqrt(Σ_i w_ik² / (count · s_i))`` times one map's at N / count each
    (16 wavelengths: 0.51 where the equal split gave 0.63; a replicate test measured 0.867× the
    equal split's noise where this rule predicts 0.857×).
    """
    if count <= 1:
        return 1.0
    from .render_table import lattice_wavelength_edges
    from .spectrum import spectral_rgb_weights, spread_wavelengths_nm

    w = np.asarray(spectral_rgb_weights(spread_wavelengths_nm(count)), dtype=float)
    share = np.diff(lattice_wavelength_edges(w))
    return float(np.sqrt((w * w / (count * share[:, None])).sum(axis=0)).mean())


def _per_index(n, count):
    from .render_table import MIN_ORIENTATIONS_PER_INDEX

    return max(n // count, min(n, MIN_ORIENTATIONS_PER_INDEX))


def _lattice_choice(pixel, budget, e_ref=E_REF, n_ref=N_REF, p_ref=P_REF_DEG, count=1, exponent=0.5):
    """``(orientations, predicted error)``: fewest N (a power of 2) with predicted error ≤ budget.

    ``E(N) = e_ref · (n_ref / N_index)^β · (p_ref / pixel) · spectral_noise_factor(count)``
    with ``N_index`` the orientations each of ``count`` indices gets (:func:`_per_index`),
    β = ``exponent`` above ``n_ref`` and ``LATTICE_EXPONENT_BELOW`` below it (the safe side
    of the measured rates both ways); ``MAX_ORIENTATIONS`` when none is enough.
    """
    factor = spectral_noise_factor(count)
    n = MIN_ORIENTATIONS
    while True:
        ratio = n_ref / _per_index(n, count)
        predicted = e_ref * ratio ** (exponent if ratio <= 1.0 else max(exponent, LATTICE_EXPONENT_BELOW)) * (p_ref / pixel) * factor
        if predicted <= budget or n >= MAX_ORIENTATIONS:
            return n, float(predicted)
        n *= 2


def _joint_choice(pixel, budget, probe, one_wavelength_error, lattice_pixel):
    """Wavelengths and orientations sharing ``budget``: the cheapest pair within it.

    Work is about ``max(N, count · MIN_ORIENTATIONS_PER_INDEX)`` lattice orientations (oriented
    populations) or ``count`` profiles (``random`` only); ties go to fewer wavelengths. If no
    pair fits, the most wavelengths and orientations.

    Returns ``(count, colour_error, orientations, lattice_error)``.
    """
    from .render_table import MIN_ORIENTATIONS_PER_INDEX

    errors = colour_errors(pixel, one_wavelength_error) if one_wavelength_error is not None else {1: 0.0}
    best = None
    for count in sorted(errors):
        rest = budget - errors[count]
        if rest <= 0.0:
            continue
        if probe.lattice_error is None:
            n, lattice = MIN_ORIENTATIONS, 0.0  # random populations only: no lattice
            cost = count
        else:
            n, lattice = _lattice_choice(lattice_pixel, rest, probe.lattice_error, probe.orientations, probe.pixel_deg,
                                         count, LATTICE_EXPONENT)
            if lattice > rest:
                continue
            cost = max(n, count * MIN_ORIENTATIONS_PER_INDEX)
        if best is None or cost < best[0]:
            best = (cost, count, errors[count], n, lattice)
    if best is None:
        count = max(errors)
        if probe.lattice_error is None:
            return count, errors[count], MIN_ORIENTATIONS, 0.0
        n, lattice = _lattice_choice(lattice_pixel, 0.0, probe.lattice_error, probe.orientations, probe.pixel_deg,
                                     count, LATTICE_EXPONENT)
        return count, errors[count], n, lattice
    return best[1], best[2], best[3], best[4]


def worth_probing(scene):
    """Whether the view probe can pay for itself: any oriented population, or colour.

    A monochrome scene of ``random`` crystals bakes from one deviation profile in about the
    time the probe takes, and has no lattice to size.
    """
    return scene.optics.spectral or any(p.orientation.kind != "random" for p in scene.populations)


def plan(camera, tolerance=0.01, disk_diameter_deg=0.53, spectral=True, scene=None, cache=None, probe=None):
    """Choose bake settings for ``camera`` within ``tolerance`` (relative L1).

    Parameters
    ----------
    camera : CameraView
    tolerance : float
        Target relative L1 error of the baked map (e.g. 0.01 = 1 %).
    disk_diameter_deg : float
        Solar disk diameter (the halo's own blur).
    spectral : bool
        Whether colour is wanted at all (monochrome → one wavelength).
    scene : Scene, optional
        The scene to bake. Given it (and :func:`worth_probing`), the camera's view is probed
        (:func:`probe_view`): the lattice is sized by the noise measured there, and the
        plan drops path classes and wavelengths by what the view shows; ``spectral`` then
        follows the scene's optics.
    cache : TableCache, optional
        Tables of the probe.
    probe : ViewProbe, optional
        A probe of this scene and camera already taken (at the plan's table cell).

    Returns
    -------
    AutoPlan
    """
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and 0.0 < tolerance < 1.0):
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance!r}")
    floor_deg = max(disk_diameter_deg / 2.0, 0.1)
    pixel = float(np.clip(camera.pixel_deg, floor_deg, MAX_MAP_PIXEL_DEG))
    width = int(4 * math.ceil(90.0 / pixel - 1e-6))  # 1e-6: Blender's float32 angles
    height = width // 2
    pixel = 360.0 / width
    # Tables: the first-order cell model is accurate to ~1e-4 rad at 1° cells; 2° at coarse maps,
    # but not for oriented crystals of a known scene: S3's columns (σ 1°) in a 64-px thumbnail
    # are 11% off at 2° cells (bench auto), and a tilt below the cell is warned about anyway.
    table_res = 1.0 if pixel < 0.5 else 2.0
    if scene is not None and any(p.orientation.kind != "random" for p in scene.populations):
        table_res = 1.0
    path_filter, path_error, shares, probe_seconds = None, 0.0, (), 0.0
    one_error = None
    if scene is not None:
        spectral = scene.optics.spectral
    if probe is None and scene is not None and worth_probing(scene):
        probe = probe_view(scene, camera, table_res, cache=cache, map_width=width)
    if probe is not None:
        path_filter, path_error = choose_paths(probe, PATH_FRACTION * tolerance)
        shares, probe_seconds = probe.class_shares, probe.seconds
        if spectral:
            one_error = probe.one_wavelength_error(path_filter or PATH_CLASSES)
    if probe is None:
        if spectral:
            count, colour_error = _wavelength_choice(pixel, tolerance, None)
        else:
            count, colour_error = 1, 0.0
        n, predicted = _lattice_choice(pixel, tolerance - path_error)
    else:
        # Errors add at most linearly: the paths took theirs, colour and lattice share the rest.
        count, colour_error, n, predicted = _joint_choice(pixel, tolerance - path_error, probe,
                                                          one_error if spectral else None, pixel)
    trial, lattice_budget = None, max(0.0, tolerance - path_error - colour_error)
    if probe is not None and probe.lattice_error is not None and lattice_budget > 0.0:
        t, _ = _lattice_choice(pixel, lattice_budget, probe.lattice_error, probe.orientations, probe.pixel_deg,
                               count, VERIFY_EXPONENT)
        if t <= VERIFY_MAX_FRACTION * n:
            trial = t
    return AutoPlan(width, height, pixel, table_res, n, count, float(tolerance), predicted, colour_error,
                    path_filter, path_error, shares, probe_seconds, trial, lattice_budget)


def merge_plans(plans):
    """One plan that serves every plan of ``plans`` (the same camera, e.g. several sun elevations).

    The union of the kept path classes, the most wavelengths and orientations, the largest
    predicted errors; the probes' times add up.
    """
    plans = list(plans)
    if not plans:
        raise ValueError("merge_plans needs at least one plan")
    kept = set()
    for p in plans:
        kept |= set(p.path_filter or PATH_CLASSES)
    return replace(
        plans[0],
        path_filter=None if kept >= set(PATH_CLASSES) else tuple(n for n in PATH_CLASSES if n in kept),
        orientations=max(p.orientations for p in plans),
        wavelength_count=max(p.wavelength_count for p in plans),
        predicted_lattice_error=max(p.predicted_lattice_error for p in plans),
        predicted_colour_error=max(p.predicted_colour_error for p in plans),
        predicted_path_error=max(p.predicted_path_error for p in plans),
        class_shares=plans[0].class_shares if len(plans) == 1 else (),
        probe_seconds=sum(p.probe_seconds for p in plans),
        trial_orientations=(None if any(p.trial_orientations is None for p in plans)
                            else max(p.trial_orientations for p in plans)),
        lattice_budget=min(p.lattice_budget for p in plans),
    )


def planned_scene(scene, auto):
    """``scene`` as the plan bakes it: its path filter and (spectral) its wavelength count.

    A scene's own ``path_filter`` stays when the plan drops nothing (the plan's is a subset of it).
    """
    from .scene import Optics
    from .spectrum import spread_wavelengths_nm

    optics = scene.optics
    if optics.spectral:
        optics = Optics(refractive_index=None, wavelengths_nm=tuple(float(w) for w in spread_wavelengths_nm(auto.wavelength_count)))
    return replace(scene, optics=optics, path_filter=scene.path_filter if auto.path_filter is None else auto.path_filter)


def planned_quality(auto, integrator="lattice", cone_kinds=None):
    """The ``table`` method's quality of the plan (:class:`render_table.TableQuality`; ``cone_kinds``
    as there)."""
    from .render_table import TableQuality

    return TableQuality("auto", auto.table_resolution_deg, auto.orientations, integrator, cone_kinds=cone_kinds)


def view_difference(a, b, camera, sun_dir):
    """``Σ |b − a| Ω / Σ a Ω`` of two equirect maps (H, W[, C]) as ``camera`` sees them.

    Through the camera's pinhole at up to half a map pixel (:meth:`PinholeProjection.resample`),
    or over the whole sphere when the camera has none (``camera`` None too); outside
    ``SUN_EXCLUDE_RAD`` of the sun. Channels are summed.
    """
    from .projection import EquirectProjection

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    sphere = EquirectProjection(a.shape[1], a.shape[0])
    pixel = 360.0 / a.shape[1]
    view = None
    if camera is not None:
        fov_deg = math.degrees(camera.fov_rad)
        view = camera.projection(max_width=max(PROBE_MIN_WIDTH, math.ceil(fov_deg / (0.5 * pixel))))
    if view is None:
        omega = view_weights(sphere, sun_dir)
    else:
        k = int(np.clip(math.ceil(fov_deg / view.width / pixel), 1, 8))
        a, b, omega = view.resample(a, supersample=k), view.resample(b, supersample=k), view_weights(view, sun_dir)
    if a.ndim == 3:
        omega = omega[..., None]
    total = float(np.sum(a * omega))
    return float(np.sum(np.abs(b - a) * omega)) / total if total > 0.0 else 0.0


def render_verified(render, auto, camera, sun_dir, accepted=None, quality=None):
    """Bake a plan, first trying fewer orientations and checking their noise.

    The plan's count is sized with random sampling's N^−½ (the safe side of the lattice's
    measured rates), which gave some views 4–16× the orientations they needed (bench auto,
    2026-12-15). With ``auto.trial_orientations`` set (:func:`plan`), two renders on
    independently scrambled lattices (offsets 0 and 1) at that count are made; their
    difference in the camera's view divided by √2 bounds the noise of their mean from above
    (independent Gaussian noise: the mean's is the difference / 2; coherent modes read
    higher). Within ``auto.lattice_budget`` their mean is the bake (about the work of the trial
    count × 2); otherwise the plan's own count is rendered (on offset 2).

    Parameters
    ----------
    render : callable
        ``render(TableQuality)`` → an object with an ``rgb`` (H, W, 3) equirect map (e.g. a
        :class:`render.RenderResult`), or the map itself.
    auto : AutoPlan
    camera : CameraView or None
        The view the tolerance holds in (None: the whole sphere).
    sun_dir : array_like, shape (3,)
    accepted : bool, optional
        Skip the check and take this decision (the same bake at another map size).
    quality : TableQuality, optional
        The plan's quality (:func:`planned_quality`, the default) with another integrator.

    Returns
    -------
    result, check
        ``render``'s result (with the mean map when the trial is accepted) and a dict:
        ``trial_orientations``, ``measured_noise`` (None if not checked), ``accepted``,
        ``orientations`` (per render, as used), ``renders``.
    """
    import copy

    quality = quality or planned_quality(auto)
    trial = auto.trial_orientations
    if trial is None or accepted is False:
        return render(quality), {"trial_orientations": trial, "measured_noise": None, "accepted": False,
                                 "orientations": auto.orientations, "renders": 1}
    first = render(replace(quality, orientations=trial, lattice_offset=0))
    second = render(replace(quality, orientations=trial, lattice_offset=1))
    rgb_a = first.rgb if hasattr(first, "rgb") else first
    rgb_b = second.rgb if hasattr(second, "rgb") else second
    noise = None
    if accepted is None:
        noise = view_difference(rgb_a, rgb_b, camera, sun_dir) / math.sqrt(2.0)
        accepted = noise <= auto.lattice_budget
    check = {"trial_orientations": trial, "measured_noise": noise, "accepted": bool(accepted),
             "orientations": trial, "renders": 2}
    if not accepted:
        check.update(orientations=auto.orientations, renders=3)
        return render(replace(quality, lattice_offset=2)), check
    mean = (0.5 * (np.asarray(rgb_a, dtype=np.float64) + np.asarray(rgb_b, dtype=np.float64))).astype(np.float32)
    if not hasattr(first, "rgb"):
        return mean, check
    result = copy.copy(first)
    result.rgb = mean
    return result, check
