"""``python -m halo_addon.bench auto``: the ``auto`` quality against the full bake (issue 5 §4).

For each scene (DESIGN §4) and camera, the full bake — the ``final`` preset over the whole sky at
1440×720 with the scene's own optics — and the ``auto`` plan for that camera
(:func:`halo_addon.core.auto.plan` with the scene: map size, table, orientations, wavelengths,
path classes) are rendered with the ``table`` method and looked at through the camera
(:meth:`PinholeProjection.resample`, sub-samples about one map pixel apart, as the World shader
looks the map up). Errors are relative L1 over the camera's pixels, solid-angle weighted,
channels summed, excluding 2° around the sun (DESIGN §4's rule in the camera's own view):
``E = Σ |a − f| Ω / Σ f Ω``.

- ``error``: auto's choices (table, orientations, wavelengths, paths) rendered on the full bake's
  1440×720 grid, against the *converged* full bake (:func:`converged_bake`: the same settings
  at ``CONVERGED_ORIENTATIONS`` without beam thinning): what the tolerance bounds. (``--quick``
  measures against the full bake itself.)
- ``map``: auto's map at its own size against the same choices at 1440×720. Both are pixel means
  looked up bilinearly; where a camera pixel is finer than a map pixel, sharp halo edges (plates'
  sundogs) differ between any two grids by several per cent — the full bake's own grid differs
  from a 2× finer one by as much — so this is reported, not held to the tolerance.
- ``full_error``: the full bake's own error against the same yardstick, for comparison: where
  it is above the tolerance, the full bake is no better than auto there.

Times are the median of ``--repeats`` runs (wall and process CPU) with the tables in memory (the full bake
is rendered once first, untimed, which bakes or loads its tables; so is an auto plan that may
need tables of its own: spectral, or ``random`` only at a 2° cell); ``auto`` is timed as
plan (the view probe) + bake at its own map size. The 1-minute load average is recorded: the
machine may be shared.

Writes ``auto.json`` and ``auto.md`` into ``--out`` (default ``<bench dir>/auto``).
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
import statistics
import time

import numpy as np

from ..core.auto import CameraView, SUN_EXCLUDE_RAD, plan, planned_quality, planned_scene, render_verified
from ..core.projection import EquirectProjection
from ..core.render import refractive_indices
from ..core.render_table import EXACT_TIERS, QUALITY_PRESETS, TableQuality, render_table
from .measure import _mix, _rgb_from_maps, bench_dir, scene_sun_dir, table_cache
from .scenes import build_scenes, is_random_only

#: The full bake: the Final preset over the whole sky.
FULL_SIZE = (1440, 720)
FULL_PRESET = "final"
#: Tolerances of the full run and of ``--quick``.
TOLERANCES = (0.02, 0.05)
QUICK_TOLERANCES = (0.05,)
FULL_SCENES = ("S1", "S2", "S3", "S4", "S6")
QUICK_SCENES = ("S1", "S2")
REPEATS = 3
#: Camera sub-samples per pixel side are capped (a 64-px thumbnail of 100° needs 6 per side).
MAX_SUPERSAMPLE = 8
#: The yardstick: the full bake's settings (table, map, wavelengths, paths) converged in the
#: lattice — 8× Final's orientations, no beam thinning. Auto's error and the full bake's own
#: are both measured against it (the full bake's own error reached 3.6% in S6's wide view and
#: 6.8% in its anthelic one: no yardstick for a 2% tolerance).
CONVERGED_ORIENTATIONS = 1 << 22
#: Its lattice offset is none that a bake or a noise probe uses (they take offsets 0 … 3):
#: a yardstick sharing the lattice points of what it judges reads that lattice's noise as 0.
CONVERGED_LATTICE_OFFSET = 1000
#: Bump when the renderer changes the integral the converged map stands for (cached on disk).
#: A new quadrature rule alone leaves a cached one a valid, independent yardstick: the run of
#: 2026-12-15 02:40 judged Sobol'-lattice plans against yardsticks built on the R3 lattice.
#: 3: the lattice's exit directions exact from the path (the 1° cell's integral moved by
#: 0.4–0.6 % on the benchmark scenes' whole sky).
CONVERGED_VERSION = 3


@dataclass(frozen=True)
class CameraCase:
    """A camera of the benchmark, placed relative to the scene's sun."""

    name: str
    description: str
    fov_deg: float
    width_px: int
    height_px: int
    aim: str  # "sun", "22", "anti"

    def view(self, scene):
        """The :class:`CameraView` of this case in ``scene``'s frame (up = +Z)."""
        s = scene_sun_dir(scene)
        if self.aim == "sun":
            look = s
        elif self.aim == "22":
            # On the 22° ring level with the sun: turned 22° about the axis ⊥ sun and horizontal.
            side = np.cross(np.array([0.0, 0.0, 1.0]), s)
            side /= np.linalg.norm(side)
            look = math.cos(math.radians(22.0)) * s + math.sin(math.radians(22.0)) * side
        elif self.aim == "anti":
            # The anthelic point: the sun's elevation, the opposite azimuth.
            look = np.array([-s[0], -s[1], s[2]])
        else:
            raise ValueError(f"unknown aim {self.aim!r}")
        return CameraView(math.radians(self.fov_deg), self.width_px, self.height_px,
                          tuple(float(x) for x in look / np.linalg.norm(look)))


CAMERAS = (
    CameraCase("wide", "1920×1080, 100° at the sun", 100.0, 1920, 1080, "sun"),
    CameraCase("tele22", "1920×1080, 8° on the 22° halo", 8.0, 1920, 1080, "22"),
    CameraCase("thumb", "64×64, 100° at the sun", 100.0, 64, 64, "sun"),
    CameraCase("anti", "1920×1080, 60° at the anthelic point", 60.0, 1920, 1080, "anti"),
)
QUICK_CAMERAS = ("wide", "tele22")


def render_map(scene, width, height, quality, cache):
    """``table`` render of ``scene`` on a ``width × height`` equirect: RGB (H, W, 3) in 1/sr."""
    n_values, wavelengths = refractive_indices(scene.optics)
    result = render_table(scene, EquirectProjection(int(width), int(height)), n_values, quality=quality, cache=cache,
                          mix=_mix(wavelengths))
    return _rgb_from_maps(result.maps, wavelengths is not None)


def camera_error(rgb, ref_rgb, camera, sun_dir):
    """Relative L1 of equirect ``rgb`` against ``ref_rgb`` as ``camera`` sees them.

    Parameters
    ----------
    rgb, ref_rgb : ndarray, shape (H, W, 3) and (H', W', 3)
        Equirect maps (any sizes), 1/sr.
    camera : CameraView
        With a direction and a pinhole field of view.
    sun_dir : array_like, shape (3,)

    Returns
    -------
    float
        ``Σ |a − f| Ω / Σ f Ω`` over the camera's pixels farther than 2° from the sun.
    """
    view = camera.projection()
    if view is None:
        raise ValueError("camera_error needs a pinhole camera (a direction and a field of view below 170°)")
    map_pixel_deg = 360.0 / min(rgb.shape[1], ref_rgb.shape[1])
    k = int(np.clip(math.ceil(camera.pixel_deg / map_pixel_deg), 1, MAX_SUPERSAMPLE))
    a = view.resample(rgb, supersample=k)
    f = view.resample(ref_rgb, supersample=k)
    omega = view.solid_angles()
    d = view.pixel_directions()
    omega = np.where(d @ np.asarray(sun_dir, dtype=float) > math.cos(SUN_EXCLUDE_RAD), 0.0, omega)
    den = float(np.sum(np.abs(f).sum(axis=-1) * omega))
    return float(np.sum(np.abs(a - f).sum(axis=-1) * omega)) / den if den > 0.0 else 0.0


def _timed(fn, repeats):
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, statistics.median(wall), statistics.median(cpu), wall


def full_bake(scene, cache, repeats):
    """The full bake of ``scene``: ``(rgb, wall_s, cpu_s, all_wall_s)``."""
    quality = QUALITY_PRESETS[FULL_PRESET]
    render_map(scene, *FULL_SIZE, quality, cache)  # tables loaded or baked, untimed
    return _timed(lambda: render_map(scene, *FULL_SIZE, quality, cache), repeats)


def converged_bake(scene, cache, root=None):
    """The yardstick of ``scene`` (RGB, ``FULL_SIZE``): the full bake converged in the lattice.

    ``CONVERGED_ORIENTATIONS`` with every beam at every orientation; ``random``-only scenes have
    no lattice, so theirs is the full bake itself. Cached under ``<bench dir>/auto`` by the
    scene and settings (several minutes for S6)."""
    import hashlib

    quality = QUALITY_PRESETS[FULL_PRESET]
    if is_random_only(scene):
        return render_map(scene, *FULL_SIZE, quality, cache)
    payload = {"scene": repr(scene), "size": FULL_SIZE, "table": quality.table_resolution_deg,
               "orientations": CONVERGED_ORIENTATIONS, "version": CONVERGED_VERSION}
    if any(p.orientation.kind == "random" for p in scene.populations):
        # the full bake's random crystals take their own table cell (0.5° in Final since 2026-12-22)
        payload["random_table"] = quality.random_resolution_deg()
    key = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
    folder = root or os.path.join(bench_dir(), "auto")
    path = os.path.join(folder, f"converged_{key}.npy")
    if os.path.exists(path):
        return np.load(path)
    converged = TableQuality("converged", quality.table_resolution_deg, CONVERGED_ORIENTATIONS, beam_tiers=EXACT_TIERS,
                             lattice_offset=CONVERGED_LATTICE_OFFSET,
                             random_table_resolution_deg=quality.random_table_resolution_deg)
    rgb = render_map(scene, *FULL_SIZE, converged, cache)
    os.makedirs(folder, exist_ok=True)
    np.save(path + ".tmp.npy", rgb)
    os.replace(path + ".tmp.npy", path)
    return rgb


def auto_case(scene, camera, tolerance, full_rgb, cache, repeats, converged_rgb=None):
    """Plan + bake of ``auto`` for one camera and tolerance, and its error in the camera's view (dict).

    The error is against ``converged_rgb`` when given (and the full bake's own error beside it),
    else against the full bake."""
    view = camera.view(scene)
    sun = scene_sun_dir(scene)

    def run():
        auto = plan(view, tolerance, math.degrees(scene.sun.disk_diameter_rad), scene=scene, cache=cache)
        t0, c0 = time.perf_counter(), time.process_time()
        planned = planned_scene(scene, auto)
        rgb, check = render_verified(lambda q: render_map(planned, auto.map_width, auto.map_height, q, cache),
                                     auto, view, sun)
        return auto, rgb, check, time.perf_counter() - t0, time.process_time() - c0

    if scene.optics.spectral or is_random_only(scene):
        run()  # tables the full bake did not load (the plan's wavelengths, a 2° cell): untimed
    (auto, rgb, check, bake_s, bake_cpu_s), wall, cpu, all_wall = _timed(run, repeats)
    # the same bake (the same decision) on the full bake's grid
    same_grid, _ = render_verified(lambda q: render_map(planned_scene(scene, auto), *FULL_SIZE, q, cache),
                                   auto, view, sun, accepted=check["accepted"])
    yardstick = full_rgb if converged_rgb is None else converged_rgb
    err = camera_error(same_grid, yardstick, view, sun)
    full_error = None if converged_rgb is None else camera_error(full_rgb, converged_rgb, view, sun)
    return {"full_error": full_error, "yardstick": "full" if converged_rgb is None else "converged",
        "map_error": camera_error(rgb, same_grid, view, sun),
        "tolerance": tolerance, "map": [auto.map_width, auto.map_height], "map_pixel_deg": auto.map_pixel_deg,
        "table_resolution_deg": auto.table_resolution_deg, "orientations": check["orientations"],
        "planned_orientations": auto.orientations, "verification": check,
        "wavelengths": auto.wavelength_count, "path_filter": list(auto.path_filter) if auto.path_filter else None,
        "class_shares": dict(auto.class_shares), "predicted_lattice_error": auto.predicted_lattice_error,
        "predicted_colour_error": auto.predicted_colour_error, "predicted_path_error": auto.predicted_path_error,
        "auto_wall_s": wall, "auto_cpu_s": cpu, "auto_all_wall_s": all_wall, "probe_s_last": auto.probe_seconds,
        "bake_s_last": bake_s, "bake_cpu_s_last": bake_cpu_s, "error": err, "within_tolerance": bool(err <= tolerance),
        "load_average_1min": os.getloadavg()[0],
    }


def run_bench(scene_names, camera_names, tolerances, repeats, cache=None, log=print, converged=True):
    """All cases: a dict ready for JSON (``rows`` per scene × camera × tolerance).

    ``converged=False`` measures against the full bake instead of :func:`converged_bake`
    (``full_error`` is then None).
    """
    from .speed_accuracy import machine_info

    cache = cache or table_cache()
    scenes = build_scenes()
    cameras = [c for c in CAMERAS if c.name in camera_names]
    doc = {"machine": machine_info(), "full_bake": {"preset": FULL_PRESET, "size": list(FULL_SIZE),
           "orientations": QUALITY_PRESETS[FULL_PRESET].orientations,
           "table_resolution_deg": QUALITY_PRESETS[FULL_PRESET].table_resolution_deg},
           "repeats": repeats, "metric": "relative L1 in the camera's view (2° around the sun excluded)", "rows": []}
    started = time.perf_counter()
    for name in scene_names:
        scene = scenes[name][0]
        full_rgb, full_wall, full_cpu, full_all = full_bake(scene, cache, repeats)
        t0 = time.perf_counter()
        converged_rgb = converged_bake(scene, cache) if converged else None
        log(f"{name}: full bake {full_wall:.2f} s wall, {full_cpu:.2f} s CPU; yardstick {time.perf_counter() - t0:.0f} s")
        for camera in cameras:
            for tol in tolerances:
                row = auto_case(scene, camera, tol, full_rgb, cache, repeats, converged_rgb)
                row.update({"scene": name, "camera": camera.name, "camera_description": camera.description,
                            "full_wall_s": full_wall, "full_cpu_s": full_cpu, "full_all_wall_s": full_all,
                            "saved_wall": 1.0 - row["auto_wall_s"] / full_wall, "saved_cpu": 1.0 - row["auto_cpu_s"] / full_cpu})
                doc["rows"].append(row)
                log(format_row(row))
    doc["total_seconds"] = time.perf_counter() - started
    doc["load_average_at_end"] = os.getloadavg()
    return doc


def _paths(row):
    if row["path_filter"] is None:
        return "all"
    dropped = [k for k in row["class_shares"] if k not in row["path_filter"]]
    return "−" + ",".join(dropped)


def _orientations(row):
    """``2^k``, or ``2×2^k ✓`` for an accepted verified trial (two renders of 2^k, averaged),
    ``2^k ✗`` when a trial failed and the plan's 2^k was rendered after it."""
    text = f"2^{int(round(math.log2(row['orientations'])))}"
    check = row.get("verification") or {}
    if check.get("renders", 1) == 2:
        return f"2×{text} ✓"
    if check.get("renders", 1) == 3:
        return f"{text} ✗ (trial 2×2^{int(round(math.log2(check['trial_orientations'])))})"
    return text


def format_row(row):
    return (f"| {row['scene']} | {row['camera']} | {100 * row['tolerance']:g}% | {row['map'][0]}×{row['map'][1]} "
            f"{row['table_resolution_deg']:g}° {_orientations(row)} | {row['wavelengths']} | "
            f"{_paths(row)} | {row['full_wall_s']:.2f} ({row['full_cpu_s']:.2f}) | {row['auto_wall_s']:.2f} ({row['auto_cpu_s']:.2f}) | "
            f"{100 * row['saved_cpu']:.0f}% | {100 * row['error']:.2f}% | {_pct(row.get('full_error'))} | "
            f"{'yes' if row['within_tolerance'] else 'NO'} | {_pct(row['map_error'])} |")


def _pct(x):
    return "—" if x is None else f"{100 * x:.2f}%"


def markdown(doc):
    m = doc["machine"]
    lines = [
        "# `auto` against the full bake",
        "",
        f"Full bake: `{doc['full_bake']['preset']}` preset over the whole sky, "
        f"{doc['full_bake']['size'][0]}×{doc['full_bake']['size'][1]}, "
        f"{doc['full_bake']['table_resolution_deg']:g}° table, 2^{int(round(math.log2(doc['full_bake']['orientations'])))} orientations. "
        f"Error: {doc['metric']}: auto's choices on the full bake's grid against the full bake converged in the "
        f"lattice (2^{int(round(math.log2(CONVERGED_ORIENTATIONS)))} orientations, no beam thinning; `--quick`: against the full bake), "
        f"with the full bake's own error beside it; "
        f"map: auto's map size against that grid (reported, not held to the tolerance). "
        f"Times: median of {doc['repeats']}, seconds wall (CPU), tables in memory; auto = plan (view probe) + bake.",
        f"Machine: {m['cpu']}, {m['cores']} cores, shared (load average {m['load_average_at_start']} at start, "
        f"{[round(x, 2) for x in doc['load_average_at_end']]} at end); run took {doc['total_seconds']:.0f} s.",
        "",
        "| scene | camera | tolerance | auto map, table, orientations | λ | paths | full s (CPU) | auto s (CPU) | CPU saved | error | full bake's error | error ≤ tol | map |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [format_row(r) for r in doc["rows"]]
    lines += ["", "Cameras: " + "; ".join(f"{c.name} = {c.description}" for c in CAMERAS) + ".",
              "Paths: the classes `auto` dropped (reflection, 60 = 60° wedge, 90 = 90° wedge, internal).",
              "Orientations: `2×2^k ✓` a verified trial accepted (two independently scrambled renders of 2^k, "
              "averaged); `2^k ✗ (trial …)` a trial whose measured noise exceeded the lattice budget, then the plan's "
              "2^k (core.auto.render_verified)."]
    return "\n".join(lines) + "\n"


def add_parser(subparsers):
    p = subparsers.add_parser("auto", help="the auto quality against the full bake, error in the camera's view (issue 5 §4)")
    p.add_argument("--quick", action="store_true", help=f"scenes {','.join(QUICK_SCENES)}, cameras {','.join(QUICK_CAMERAS)}, "
                   f"tolerance {QUICK_TOLERANCES}, one run each, against the full bake itself (under a minute)")
    p.add_argument("--scenes", default=None, help=f"comma-separated (default {','.join(FULL_SCENES)})")
    p.add_argument("--cameras", default=None, help=f"comma-separated from {','.join(c.name for c in CAMERAS)}")
    p.add_argument("--tolerances", default=None, help="comma-separated fractions (default 0.02,0.05)")
    p.add_argument("--repeats", type=int, default=None, help=f"timed runs per point (default {REPEATS}; --quick 1)")
    p.add_argument("--out", default=None, help="output folder (default <bench dir>/auto)")
    p.set_defaults(func=run)


def _names(text, default, allowed):
    names = default if text is None else tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [n for n in names if n not in allowed]
    if bad:
        raise SystemExit(f"unknown name(s) {bad}; available: {list(allowed)}")
    return names


def run(args):
    scenes = _names(args.scenes, QUICK_SCENES if args.quick else FULL_SCENES, tuple(build_scenes()))
    cameras = _names(args.cameras, QUICK_CAMERAS if args.quick else tuple(c.name for c in CAMERAS), tuple(c.name for c in CAMERAS))
    tolerances = QUICK_TOLERANCES if args.quick else TOLERANCES
    if args.tolerances:
        tolerances = tuple(float(t) for t in args.tolerances.split(","))
    repeats = args.repeats or (1 if args.quick else REPEATS)
    doc = run_bench(scenes, cameras, tolerances, repeats, converged=not args.quick)
    doc["quick"] = bool(args.quick)
    out = args.out or os.path.join(bench_dir(), "auto")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "auto.json"), "w") as f:
        json.dump(doc, f, indent=1)
    text = markdown(doc)
    with open(os.path.join(out, "auto.md"), "w") as f:
        f.write(text)
    print(text)
    print(f"wrote {out}/auto.json and auto.md")
    return 0 if all(r["within_tolerance"] for r in doc["rows"]) else 1
