"""Error and CPU time of the cone integration against the lattice path, benchmark scenes S2 and S3.

Usage::

    .venv/bin/python scripts/compare_cone.py [--scenes S2 S3] [--resolutions 1 0.5]
        [--lattice] [--self-check] [--mc-rays 4194304] [--json out.json]

For each scene and table resolution it renders the population with
:func:`halo_addon.core.render_cone.render_cone` through the same driver as
:func:`halo_addon.core.render_table.render_table` (bench table cache, 2× supersampled equirect,
solar-disk convolution, binning) and reports the standard-metric error against the cached
benchmark reference (made with the lattice method at (0.5°, 2^22): it carries its own
table-resolution error), CPU seconds (``time.process_time``), wall seconds and the load
average. ``--lattice`` renders the lattice path at (1°, 2^19) alongside; ``--self-check``
compares cone at 0.5° with cone at 0.25° (a 0.25° table is baked if missing: minutes);
``--mc-rays`` compares both against ``montecarlo`` at the coarse metric.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from halo_addon.bench.measure import bench_dir, error, table_cache  # noqa: E402
from halo_addon.bench.reference import full_reference_specs, load_reference  # noqa: E402
from halo_addon.bench.scenes import build_scenes  # noqa: E402
from halo_addon.core.conventions import sun_direction  # noqa: E402
from halo_addon.core.maps import convolve_solar_disk  # noqa: E402
from halo_addon.core.projection import EquirectProjection  # noqa: E402
from halo_addon.core.render_cone import ConeSettings, render_cone  # noqa: E402
from halo_addon.core.render_table import SUPERSAMPLE, TableQuality, _bin_to, _finer_projection, render_table  # noqa: E402
from halo_addon.core.table3d import TableSpec  # noqa: E402

WIDTH, HEIGHT = 1440, 720


def render_scene_cone(scene, resolution_deg, cache, settings=None, width=WIDTH, height=HEIGHT):
    """render_table's driver with render_cone for every population: ``(map (H, W), forward, cpu_s, wall_s)``.

    Table loading is not timed (the lattice figures below are timed the same way: warm cache).
    """
    projection = EquirectProjection(width, height)
    sun = scene.sun
    s_world = sun_direction(sun.elevation_rad, sun.azimuth_rad)
    weights = np.array([p.weight for p in scene.populations], dtype=float)
    weights /= weights.sum()
    n = float(scene.optics.refractive_index)
    tables = [cache.get(TableSpec(p.aspect, n, resolution_deg, scene.max_internal))[0] for p in scene.populations]
    c0, w0 = time.process_time(), time.perf_counter()
    fine = _finer_projection(projection, SUPERSAMPLE)
    acc = np.zeros((fine.height, fine.width))
    forward = 0.0
    for pop, w, table in zip(scene.populations, weights, tables):
        m, fwd = render_cone(table, pop, s_world, sun.disk_diameter_rad, fine, scene.path_filter, settings)
        acc += w * m
        forward += w * fwd
    if sun.disk_diameter_rad > 0.0:
        acc = convolve_solar_disk(acc, sun.disk_diameter_rad)
    out = _bin_to(acc, fine, projection, SUPERSAMPLE)
    return out, forward, time.process_time() - c0, time.perf_counter() - w0


def render_scene_lattice(scene, resolution_deg, orientations, cache, width=WIDTH, height=HEIGHT):
    """The existing lattice path (render_table), tables preloaded: ``(map, forward, cpu_s, wall_s)``."""
    projection = EquirectProjection(width, height)
    n = float(scene.optics.refractive_index)
    q = TableQuality("compare", resolution_deg, orientations)
    render_table(scene, EquirectProjection(64, 32), [n], quality=TableQuality("warm", resolution_deg, 1024), cache=cache)
    c0, w0 = time.process_time(), time.perf_counter()
    res = render_table(scene, projection, [n], quality=q, cache=cache)
    return np.asarray(res.maps[0], dtype=np.float64), float(res.forward_fraction[0]), time.process_time() - c0, time.perf_counter() - w0


def cached_reference(name, specs, scenes):
    """The scene's cached reference: by its current key, else the newest ``reference_<name>_*.npz``.

    The cached S2/S3 references predate table format 3 (which changed the key, not the maps'
    method), so the key lookup misses them; they are loaded, never rebuilt here.
    """
    import glob

    got = load_reference(specs[name], scenes)
    if got is not None:
        return got[0], got[1], "current key"
    files = sorted(glob.glob(os.path.join(bench_dir(), f"reference_{name}_*.npz")), key=os.path.getmtime)
    if not files:
        return None
    with np.load(files[-1]) as f:
        a = f["rgb"]
    with open(files[-1][:-4] + ".json") as f:
        meta = json.load(f)
    rgb = np.repeat(a[..., None], 3, axis=-1) if a.ndim == 2 else a
    return rgb, meta, os.path.basename(files[-1])


def _mono(m):
    return np.repeat(np.asarray(m, dtype=np.float32)[..., None], 3, axis=-1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["S2", "S3"])
    ap.add_argument("--resolutions", nargs="+", type=float, default=[1.0, 0.5])
    ap.add_argument("--lattice", action="store_true", help="also time the lattice path at (1°, 2^19)")
    ap.add_argument("--self-check", action="store_true", help="cone 0.5° against cone 0.25°")
    ap.add_argument("--mc-rays", type=int, default=0, help="montecarlo rays for a coarse-metric check")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--max-phi-parts", type=int, default=None)
    ap.add_argument("--arc-target", type=float, default=None)
    ap.add_argument("--band-sigma-fraction", type=float, default=None)
    ap.add_argument("--d-step", type=float, default=None)
    ap.add_argument("--alpha-step", type=float, default=None)
    ap.add_argument("--plate-alpha-fraction", type=float, default=None, help="plates' α step as a fraction of σ")
    ap.add_argument("--column-bands", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    overrides = {k: v for k, v in (("max_phi_parts", args.max_phi_parts), ("arc_target_deg", args.arc_target),
                                   ("band_sigma_fraction", args.band_sigma_fraction), ("d_step_deg", args.d_step),
                                   ("alpha_step_deg", args.alpha_step), ("column_bands_per_cell", args.column_bands),
                                   ("plate_alpha_sigma_fraction", args.plate_alpha_fraction))
                 if v is not None}
    settings = ConeSettings(**overrides)
    scenes = build_scenes()
    specs = full_reference_specs()
    cache = table_cache()
    rows = []
    print(f"settings: {settings}")
    for name in args.scenes:
        scene = scenes[name][0]
        got = cached_reference(name, specs, scenes)
        if got is None:
            print(f"{name}: no cached reference (build it with scripts/build_reference.py)")
            continue
        ref, meta, source = got
        print(f"{name}: reference {source}: {meta.get('setting_label')}, own estimate "
              f"{100 * meta.get('error_estimate', float('nan')):.2f}% (standard)")
        maps = {}
        mc = None
        if args.mc_rays:
            from halo_addon.core.montecarlo import render_montecarlo

            c0 = time.process_time()
            res = render_montecarlo(scene, EquirectProjection(WIDTH, HEIGHT), [scene.optics.refractive_index],
                                    n_rays=args.mc_rays, seed=1)
            mc = np.asarray(res.maps[0], dtype=np.float64)
            print(f"{name}: montecarlo {args.mc_rays} rays, {time.process_time() - c0:.1f} CPU s; "
                  f"coarse vs reference {100 * error(_mono(mc), ref, scene, 'coarse'):.2f}%")
        def report(method, table_deg, m, fwd, cpu, wall):
            row = {"scene": name, "method": method, "table_deg": table_deg, "cpu_s": cpu, "wall_s": wall,
                   "load": os.getloadavg()[0], "forward": fwd,
                   "standard_vs_reference": error(_mono(m), ref, scene, "standard"),
                   "coarse_vs_reference": error(_mono(m), ref, scene, "coarse")}
            if mc is not None:
                row["coarse_vs_mc"] = error(_mono(m), _mono(mc), scene, "coarse")
            rows.append(row)
            print(json.dumps(row))

        for res_deg in args.resolutions:
            for _ in range(args.repeats):
                m, fwd, cpu, wall = render_scene_cone(scene, res_deg, cache, settings)
            maps[res_deg] = m
            report("cone", res_deg, m, fwd, cpu, wall)
        if args.lattice:
            report("lattice (1°, 2^19)", 1.0, *render_scene_lattice(scene, 1.0, 1 << 19, cache))
        if args.self_check:
            fine_map = render_scene_cone(scene, 0.25, cache, settings)[0]
            for res_deg, m in maps.items():
                row = {"scene": name, "method": "cone", "table_deg": res_deg, "against": "cone 0.25°",
                       "standard": error(_mono(m), _mono(fine_map), scene, "standard")}
                rows.append(row)
                print(json.dumps(row))
            row = {"scene": name, "method": "reference", "against": "cone 0.25°",
                   "standard": error(ref, _mono(fine_map), scene, "standard")}
            rows.append(row)
            print(json.dumps(row))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"settings": settings.__dict__, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
