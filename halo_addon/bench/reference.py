"""The benchmark's reference maps (DESIGN §4, issue 5 §2): a far finer ``table`` setting.

Reaching the standard metric's noise floor with Monte Carlo would take 10¹⁰+ rays, so each
scene's reference is the ``table`` method at a setting far finer than any benchmarked one,

- its own error estimated as the standard-metric difference to the next-finer setting
  (half the orientations for oriented laws, twice the table cell for random ones), which
  bounds the reference's error if the method converges monotonically;
- cross-checked against ``montecarlo`` at the coarse metric (stated ray count), and for S1
  and S2 against the independent tracer of ``shared/reference/independent_mc``.

References live in ``<bench_dir>/reference_<scene>_<key>.npz`` with a JSON sidecar (never
committed: 4–12 MB each); ``scripts/build_reference.py`` rebuilds them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import hashlib
import json
import math
import os
import time

import numpy as np

from ..core.render_table import EXACT_TIERS, REFERENCE_SUPERSAMPLE
from ..core.scene_json import scene_to_dict
from .measure import Setting, bench_dir, error, render_rgb, scene_sun_dir, table_cache
from .scenes import PAPER_SCENES, S6_WAVELENGTHS, build_scenes, is_random_only

#: The independent Monte Carlo references (read-only): ``shared/reference/independent_mc``
#: beside the project (``$HALO_INDEPENDENT_MC`` overrides).
INDEPENDENT_DIR = os.environ.get(
    "HALO_INDEPENDENT_MC",
    os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))),
                 "shared", "reference", "independent_mc"))
#: Version of the reference maps, part of every reference's key. Bump it when a change moves
#: reference maps by more than 0.01 % (standard metric); storage-only changes of the table
#: format (format 4: half-precision Jacobians, beams move by at most 0.03 of a cell) do not.
#: 4: power gradients by (node, path) neighbours (table format 3) and exact random-profile
#: pixel means (b863315).
#: 5: oriented references evaluate every beam at every orientation (``EXACT_TIERS``): the
#: default thinning of faint beams (1/4 and 1/32 of the orientations) was the largest noise of
#: the 2^22 references (S4 at 2^19: 0.75 % with the default tiers, 0.55 % with strides 1/1/4);
#: S2–S5 references on 0.25° tables (keyed by their setting, no version bump needed).
#: 6: the lattice's exit directions exact from the path (render_table.EXIT_MODELS): at 0.25°
#: the maps moved by 0.013 / 0.028 / 0.030 % (S2 / S3 / S4, common lattice); S6 on 1° tables.
#: 7: oriented maps on a 3× fine grid by default (render_table.DEFAULT_SUPERSAMPLE), the
#: references on 4× (REFERENCE_SUPERSAMPLE): the 2× grid of version 6 blurred narrow features
#: (a σ 1° subsun by 1.9 % against its closed form), unseen by references sharing that grid.
#: 8: a mixed spectral render's lattice shares its points among the wavelengths by their weight
#: in the channels (render_table.WAVELENGTH_SHARE_FLOOR): S6's map, the only mixed one; the
#: monochrome references keep version 7 (:data:`MONOCHROME_MAP_VERSION`).
REFERENCE_MAP_VERSION = 8
#: The version the monochrome references (S1–S5) were built at: nothing since moved them.
MONOCHROME_MAP_VERSION = 7
#: References whose splats' blur is taken out (render_table.TableQuality.splat_deblur, on by
#: default since 2026-12-25; a key names it only when on). The others were built without it and
#: keep it off, so their keys still find them, and their 4× grid's blur is part of every figure
#: against them. Against S2's reference built without it (2026-12-25), the deblurred points
#: read worse than the blurred ones — (0.5°, 2^19) 0.524 % against 0.504 %, its 4× grid 0.545 %
#: against the reference's own setting — while the closed-form subsun (the truth) has them
#: better: the difference was the reference's own blur. S3's rebuilt too (19 min, its check
#: included); S6 (21–40 min) is left for a later rebuild; S1 and S5 have no deblurred splats (a
#: random profile; fixed axes).
DEBLURRED_REFERENCES = ("S2", "S3", "S4")
#: The CI reference (quick_reference_spec) and the references not in DEBLURRED_REFERENCES.
REFERENCE_SPLAT_DEBLUR = False
#: Lattice offset of the references built on the scrambled lattice (S3, S6); their check is offset + 1.
REFERENCE_LATTICE_OFFSET = 1000
#: Monte Carlo rays per refractive index for the coarse cross-check (monochrome scenes).
CROSSCHECK_RAYS = 1 << 22
#: … and for the 16-wavelength S6 (every ray is traced once per wavelength).
CROSSCHECK_RAYS_SPECTRAL = 1 << 20
#: The cone's polar grid in the references that use it (S6's columns): D and α steps halved and
#: a tenth of the column blending tolerance. S3 on 0.25° tables against its 2^26 lattice
#: reference (standard metric; 2026-12-22): 0.140 % in 38 CPU-s, where the default grid gives
#: 0.255 % in 12 — the two independent integrations agree to within the lattice reference's
#: own noise.
FINE_CONE = (("d_step_deg", 0.05), ("alpha_step_deg", 0.125), ("column_kernel_tol", 0.0003))
#: S6's plates: lattice orientations per wavelength (each wavelength its own points: S2's 2^22
#: reference differs from its 2^21 replicate by 0.054 %).
SPECTRAL_PLATE_ORIENTATIONS_PER_INDEX = 1 << 21
#: Radial-profile bins for the S1 check against the independent profile, degrees.
PROFILE_BIN_DEG = 0.5
PROFILE_RANGE_DEG = (3.0, 60.0)


@dataclass(frozen=True)
class ReferenceSpec:
    """How one scene's reference is made."""

    scene: str
    setting: Setting
    check: Setting
    mc_rays: int
    width: int = 1440
    height: int = 720
    #: REFERENCE_MAP_VERSION unless a scene's map is kept across a bump (see full_reference_specs).
    map_version: int | None = None

    def key(self, scene):
        version = REFERENCE_MAP_VERSION if self.map_version is None else self.map_version
        payload = json.dumps({"scene": scene_to_dict(scene), "setting": self.setting.as_dict(),
                              "check": self.check.as_dict(), "size": [self.width, self.height],
                              "mc_rays": self.mc_rays, "table_format": version}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def full_reference_specs():
    """The full run's references.

    S1 (random): a 0.25° table, checked against 0.5°. S2, S4: (0.25°, 2^22), checked against
    half the orientations, so that the benchmarked 0.5° and 1° tables carry their
    table-resolution error into the figures. S3, whose columns converge slowest: (0.25°, 2^26)
    on lattice offset 1000, checked against an independent replicate at 2^24 (offset 1001; the
    2^24 reference of version 5 could not rank points below ~0.5 %: 0.264 % from this one).
    S5 (a one-parameter law, ξx only): (0.25°, 2^21) against 2^20. S6 (48 tables: 3 aspects ×
    16 wavelengths) is on 0.25° tables too, each law by what converges fastest for it: the
    random columns' exact profile, the plates on the lattice with 2^21 orientations per
    wavelength (offset 1000), the columns by the cone on a refined polar grid (``FINE_CONE``);
    checked against an independent replicate with half the plates' orientations (offset 1001)
    and the cone's default grid. (Until 2026-12-22 S6 was (1°, 2^23) on the lattice alone: its
    replicate differed by 0.76 % and a 2° table by 1.27 %, more than the target it judged.)
    Oriented references evaluate every beam at every orientation (``EXACT_TIERS``).
    """
    specs = {}
    x = EXACT_TIERS  # oriented references thin no beams
    grid = dict(supersample=REFERENCE_SUPERSAMPLE)
    # Lattice offsets of the rebuilt references (S3, S6): no benchmark point shares them, and
    # the check is an independent replicate, so the difference bounds the reference's own error
    # (against its own first half it over-read: S3 1.03 % where a replicate differed by 0.65 %).
    ref_offset, check_offset = REFERENCE_LATTICE_OFFSET, REFERENCE_LATTICE_OFFSET + 1
    for name, (scene, _) in build_scenes().items():
        off = dict(splat_deblur=name in DEBLURRED_REFERENCES or REFERENCE_SPLAT_DEBLUR)
        ss = dict(grid, **off)
        if is_random_only(scene):
            # (no splats: a random profile's pixel means; ``off`` only keeps its key)
            specs[name] = ReferenceSpec(name, Setting("table", 0.25, 1, **off), Setting("table", 0.5, 1, **off), CROSSCHECK_RAYS,
                                        map_version=MONOCHROME_MAP_VERSION)
        elif scene.optics.spectral:
            # 0.25° tables; the lattice for the plates (2^21 orientations per wavelength, unsplit
            # noise), the cone on a refined polar grid for the columns, the random profile exact.
            n = SPECTRAL_PLATE_ORIENTATIONS_PER_INDEX * S6_WAVELENGTHS
            mixed = dict(integrator="cone", cone_kinds=("column",), beam_tiers=x, **ss)
            specs[name] = ReferenceSpec(name, Setting("table", 0.25, n, cone_settings=FINE_CONE, lattice_offset=ref_offset,
                                                      **mixed),
                                        Setting("table", 0.25, n // 2, lattice_offset=check_offset, **mixed),
                                        CROSSCHECK_RAYS_SPECTRAL)
        elif name == "S3":
            # 2^26: 31 min CPU on this machine (2026-12-15, under load 3), its check 2^24 another 8.
            specs[name] = ReferenceSpec(name, Setting("table", 0.25, 1 << 26, beam_tiers=x, lattice_offset=ref_offset,
                                                      **ss),
                                        Setting("table", 0.25, 1 << 24, beam_tiers=x, lattice_offset=check_offset,
                                                **ss),
                                        CROSSCHECK_RAYS, map_version=MONOCHROME_MAP_VERSION)
        elif name in PAPER_SCENES:
            specs[name] = ReferenceSpec(name, Setting("table", 0.25, 1 << 21, beam_tiers=x, **ss),
                                        Setting("table", 0.25, 1 << 20, beam_tiers=x, **ss), CROSSCHECK_RAYS,
                                        map_version=MONOCHROME_MAP_VERSION)
        else:
            specs[name] = ReferenceSpec(name, Setting("table", 0.25, 1 << 22, beam_tiers=x, **ss),
                                        Setting("table", 0.25, 1 << 21, beam_tiers=x, **ss), CROSSCHECK_RAYS,
                                        map_version=MONOCHROME_MAP_VERSION)
    return specs


def quick_reference_spec(name="S2"):
    """The CI reference: 720×360, (2°, 2^15), checked against (2°, 2^14), 2^16 MC rays."""
    off = REFERENCE_SPLAT_DEBLUR
    return ReferenceSpec(name, Setting("table", 2.0, 1 << 15, splat_deblur=off), Setting("table", 2.0, 1 << 14, splat_deblur=off),
                         1 << 16, 720, 360,
                         map_version=MONOCHROME_MAP_VERSION)


def _paths(spec, scene, root):
    stem = os.path.join(root, f"reference_{spec.scene}_{spec.key(scene)}")
    return stem + ".npz", stem + ".json"


def _store(rgb):
    rgb = np.asarray(rgb, dtype=np.float32)
    if np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2]):
        return rgb[..., 0]
    return rgb


def _restore(a):
    return np.repeat(a[..., None], 3, axis=-1) if a.ndim == 2 else a


def load_reference(spec, scenes=None, root=None):
    """``(rgb (H, W, 3) float32, meta dict)`` from the cache, or ``None`` if not built."""
    scene = (scenes or build_scenes())[spec.scene][0]
    npz, side = _paths(spec, scene, root or bench_dir())
    if not (os.path.exists(npz) and os.path.exists(side)):
        return None
    with np.load(npz) as f:
        rgb = _restore(f["rgb"])
    with open(side) as f:
        meta = json.load(f)
    return rgb, meta


def get_reference(spec, scenes=None, root=None, cache=None, log=print, rebuild=False):
    """Load the reference of ``spec`` or build, check and store it."""
    if not rebuild:
        got = load_reference(spec, scenes, root)
        if got is not None:
            return got
    return build_reference(spec, scenes, root, cache, log)


def build_reference(spec, scenes=None, root=None, cache=None, log=print):
    """Render, self-check, cross-check and store one scene's reference.

    Returns
    -------
    rgb : ndarray (H, W, 3) float32
    meta : dict
        ``setting``, ``check_setting``, ``error_estimate`` (difference to the next-finer
        setting, standard metric when the size allows, else coarse), ``resolution_check``
        (oriented laws, :func:`resolution_check`), ``mc_crosscheck_coarse``,
        ``mc_rays``, ``independent`` (S1/S2 figures or None), timings.
    """
    scenes = scenes or build_scenes()
    scene = scenes[spec.scene][0]
    root = root or bench_dir()
    cache = cache or table_cache(os.path.join(root, "tables"))
    os.makedirs(root, exist_ok=True)
    metric = "standard" if spec.height % 720 == 0 else "coarse"
    log(f"[reference {spec.scene}] {spec.setting.label()} at {spec.width}x{spec.height} ...")
    t0 = time.perf_counter()
    rgb, info = render_rgb(scene, spec.setting, spec.width, spec.height, cache=cache)
    t_ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    check, _ = render_rgb(scene, spec.check, spec.width, spec.height, cache=cache)
    t_check = time.perf_counter() - t0
    est = error(check, rgb, scene, metric)
    log(f"[reference {spec.scene}] {t_ref:.1f} s; own error estimate ({spec.check.label()} vs it, {metric}): {100 * est:.3f}%")
    t0 = time.perf_counter()
    mc, _ = render_rgb(scene, Setting("montecarlo", rays=spec.mc_rays), spec.width, spec.height, seed=12345)
    t_mc = time.perf_counter() - t0
    mc_err = error(mc, rgb, scene, "coarse")
    log(f"[reference {spec.scene}] cross-check montecarlo 2^{round(math.log2(spec.mc_rays))} rays/index ({t_mc:.1f} s): "
        f"coarse-metric difference {100 * mc_err:.2f}% (includes MC noise)")
    independent = independent_check(spec.scene, scene, rgb)
    if independent:
        log(f"[reference {spec.scene}] independent tracer: {independent['summary']}")
    meta = {
        "scene": spec.scene, "key": spec.key(scene), "size": [spec.width, spec.height],
        "setting": spec.setting.as_dict(), "setting_label": spec.setting.label(is_random_only(scene)),
        "check_setting": spec.check.as_dict(), "error_estimate": est, "error_estimate_metric": metric,
        "mc_rays_per_index": spec.mc_rays, "mc_crosscheck_coarse": mc_err, "independent": independent,
        "render_seconds": t_ref, "check_seconds": t_check, "mc_seconds": t_mc,
        "tables": info.get("tables", []), "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    npz, side = _paths(spec, scene, root)
    np.savez(npz + ".tmp.npz", rgb=_store(rgb))
    os.replace(npz + ".tmp.npz", npz)
    with open(side, "w") as f:
        json.dump(meta, f, indent=1, default=float)
    return rgb, resolution_check(spec, scenes, root, cache, log)


def meta_path(scene_name, key, root=None):
    """Path of a reference's JSON sidecar."""
    return os.path.join(root or bench_dir(), f"reference_{scene_name}_{key}.json")


def resolution_check(spec, scenes=None, root=None, cache=None, log=print):
    """Add the table-resolution term to a built reference's own error estimate.

    The orientation check (half the orientations, same table) misses the error of the table's
    cell size. For oriented laws this renders the same orientations on a table twice as coarse;
    the method is first order in the cell size (see notes R3), so that difference estimates the
    reference's own resolution error (Richardson: e(2h) − e(h) ≈ e(h)). Random laws need nothing
    more: their check already is the coarser table. Stored as ``resolution_check`` in the sidecar.
    """
    scenes = scenes or build_scenes()
    scene = scenes[spec.scene][0]
    root = root or bench_dir()
    got = load_reference(spec, scenes, root)
    if got is None:
        raise FileNotFoundError(f"no reference built for {spec.scene}")
    rgb, meta = got
    if is_random_only(scene) or "resolution_check" in meta:
        return meta
    coarse = replace(spec.setting, table_resolution_deg=2.0 * spec.setting.table_resolution_deg)  # same lattice
    metric = meta["error_estimate_metric"]
    t0 = time.perf_counter()
    other, _ = render_rgb(scene, coarse, spec.width, spec.height, cache=cache or table_cache(os.path.join(root, "tables")))
    e = error(other, rgb, scene, metric)
    meta["resolution_check"] = {"setting": coarse.as_dict(), "error": e, "metric": metric,
                                "seconds": time.perf_counter() - t0}
    log(f"[reference {spec.scene}] resolution term ({coarse.label()} vs it, {metric}): {100 * e:.3f}%")
    with open(meta_path(spec.scene, meta["key"], root), "w") as f:
        json.dump(meta, f, indent=1, default=float)
    return meta


def independent_check(name, scene, rgb):
    """Compare a reference with the independent tracer's S1 profile or S2 map (None otherwise)."""
    from ..core.maps import bin_equirect, convolve_solar_disk
    from ..core.metrics import max_relative_profile_error, radial_profile, relative_l1

    mono = np.asarray(rgb[..., 0], dtype=np.float64)
    if name == "S2":
        path = os.path.join(INDEPENDENT_DIR, "s2_plates_sun20.npz")
        if not os.path.exists(path):
            return None
        with np.load(path) as f:
            ind = np.asarray(f["phase_per_sr"], dtype=np.float64)
        # The independent map has a point sun: give it the same disk as ours before the metric.
        ind = convolve_solar_disk(ind, scene.sun.disk_diameter_rad)
        if ind.shape != mono.shape:
            if ind.shape[0] % mono.shape[0]:
                return None
            ind = bin_equirect(ind, ind.shape[0] // mono.shape[0])
        e = relative_l1(mono, ind, scene_sun_dir(scene), metric="coarse")
        return {"kind": "s2_map", "coarse_l1": e, "rays": 3e7,
                "summary": f"coarse-metric difference to the 3e7-ray independent S2 map: {100 * e:.2f}% (includes its noise)"}
    if name == "S1":
        path = os.path.join(INDEPENDENT_DIR, "s1_random_columns_profile.npz")
        if not os.path.exists(path):
            return None
        with np.load(path) as f:
            edges_deg = np.asarray(f["deviation_edges_deg"], dtype=float)
            prof = np.asarray(f["phase_per_sr"], dtype=float)
        lo, hi = PROFILE_RANGE_DEG
        bins = np.arange(lo, hi + PROFILE_BIN_DEG / 2, PROFILE_BIN_DEG)
        # Re-bin the independent 0.05° profile by solid angle into the coarser rings.
        ring_omega = np.cos(np.radians(edges_deg[:-1])) - np.cos(np.radians(edges_deg[1:]))
        idx = np.searchsorted(bins, 0.5 * (edges_deg[:-1] + edges_deg[1:]), side="right") - 1
        ok = (idx >= 0) & (idx < bins.size - 1)
        num = np.bincount(idx[ok], weights=(prof * ring_omega)[ok], minlength=bins.size - 1)
        den = np.bincount(idx[ok], weights=ring_omega[ok], minlength=bins.size - 1)
        ind = num / den
        ours = radial_profile(mono, scene_sun_dir(scene), np.radians(bins))
        w = np.cos(np.radians(bins[:-1])) - np.cos(np.radians(bins[1:]))
        l1 = float(np.sum(np.abs(ours - ind) * w) / np.sum(ind * w))
        mx = max_relative_profile_error(ours, ind, 0.05)
        return {"kind": "s1_profile", "profile_l1": l1, "profile_max_rel": mx, "bin_deg": PROFILE_BIN_DEG,
                "range_deg": list(PROFILE_RANGE_DEG), "rays": 4e7,
                "summary": (f"radial profile ({PROFILE_BIN_DEG}° rings, {lo:g}–{hi:g}°) vs the 4e7-ray independent profile: "
                            f"L1 {100 * l1:.2f}%, max relative {100 * mx:.1f}% where ≥ 5% of peak "
                            "(independent: point sun; includes its noise)")}
    return None
