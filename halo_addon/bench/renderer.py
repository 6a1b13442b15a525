"""``python -m halo_addon.bench renderer``: the renderer column of DESIGN §4's target table (issue 3 §8).

Scenes S1–S4 and S6 with the ``table`` method's presets (default ``final``) at 1440×720, error at
the standard metric against the reference of :mod:`.reference` (whose own error estimate is
printed beside). Three timings per scene:

- ``warm``: tables already in memory (a second render in the same session), median of 3;
- ``cached``: tables reloaded from the on-disk cache (a fresh process), median of 3;
- ``cold``: tables baked first into an empty cache (once; ``--no-cold`` skips it).

Targets: S1 ≤ 0.5% in ≤ 1 s; the others ≤ 1% in ≤ 10 s.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time

from ..core.render_table import QUALITY_PRESETS
from .measure import Setting, bench_dir, error, preload_tables, render_rgb, table_cache
from .reference import full_reference_specs, get_reference
from .reference_cli import select_scenes
from .scenes import build_scenes, targets

RENDERER_SCENES = ("S1", "S2", "S3", "S4", "S6")
REPEATS = 3


def _setting(preset):
    q = QUALITY_PRESETS[preset]
    return Setting("table", q.table_resolution_deg, q.orientations)


def renderer_row(name, scene, preset, ref_rgb, ref_meta, cold=True, repeats=REPEATS):
    """Timings and error of one scene and preset (dict)."""
    setting = _setting(preset)
    root = os.path.join(bench_dir(), "tables")
    row = {"scene": name, "preset": preset, "setting": setting.as_dict()}
    if cold:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            render_rgb(scene, setting, 1440, 720, cache=table_cache(tmp))
            row["cold_s"] = time.perf_counter() - t0
    preload_tables(scene, setting, table_cache(root))  # on disk before the cached timings
    cached = []
    for _ in range(repeats):
        fresh = table_cache(root)  # empty memory layer: tables come from disk (baked once if missing)
        t0 = time.perf_counter()
        rgb, info = render_rgb(scene, setting, 1440, 720, cache=fresh)
        cached.append(time.perf_counter() - t0)
    row["disk_cache_hits"] = all(t["cached"] for t in info.get("tables", []))
    warm, warm_cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        render_rgb(scene, setting, 1440, 720, cache=fresh)
        warm.append(time.perf_counter() - t0)
        warm_cpu.append(time.process_time() - c0)
    row.update({"cached_s": statistics.median(cached), "cached_all_s": cached, "warm_s": statistics.median(warm),
                "warm_all_s": warm, "warm_cpu_s": statistics.median(warm_cpu),
                "load_average_1min": os.getloadavg()[0], "error": error(rgb, ref_rgb, scene, "standard"), "metric": "standard",
                "reference": ref_meta["setting_label"], "reference_error_estimate": ref_meta["error_estimate"],
                "target": targets(name).get("renderer")})
    return row


def add_parser(subparsers):
    p = subparsers.add_parser("renderer", help="renderer column of DESIGN §4's targets (issue 3 §8)")
    p.add_argument("--scenes", default=",".join(RENDERER_SCENES))
    p.add_argument("--presets", default="final", help="comma-separated table presets (preview, final, reference)")
    p.add_argument("--no-cold", action="store_true", help="skip the cold (bake from scratch) timing")
    p.add_argument("--json", default=None, metavar="PATH")
    p.set_defaults(func=run)


def format_rows(rows):
    out = [f"{'scene':<5} {'preset':<8} {'warm s':>8} {'(cpu s)':>8} {'cached s':>9} {'cold s':>8} {'error':>8}  {'target':<18} "
           f"{'met wall/cpu':<12} reference (own error)"]
    for r in rows:
        t = r["target"]
        ok = bool(t) and r["error"] <= t[0]
        met = ("yes" if ok and r["warm_s"] <= t[1] else "no") + "/" + ("yes" if ok and r["warm_cpu_s"] <= t[1] else "no")
        cold = f"{r['cold_s']:8.1f}" if "cold_s" in r else f"{'—':>8}"
        out.append(f"{r['scene']:<5} {r['preset']:<8} {r['warm_s']:8.2f} {r['warm_cpu_s']:8.2f} {r['cached_s']:9.2f} {cold} "
                   f"{100 * r['error']:7.3f}%  {f'≤{100 * t[0]:g}% in ≤{t[1]:g} s':<18} {met:<12} "
                   f"{r['reference']} ({100 * r['reference_error_estimate']:.3f}%)")
    return "\n".join(out)


def run(args):
    scenes = build_scenes()
    names = select_scenes(args.scenes, list(RENDERER_SCENES))
    presets = [s.strip() for s in args.presets.split(",") if s.strip()]
    unknown = [p for p in presets if p not in QUALITY_PRESETS]
    if unknown:
        raise SystemExit(f"unknown preset(s) {unknown}; available: {sorted(QUALITY_PRESETS)}")
    specs = full_reference_specs()
    t_start = time.perf_counter()
    rows = []
    for name in names:
        ref_rgb, ref_meta = get_reference(specs[name], scenes)
        for preset in presets:
            rows.append(renderer_row(name, scenes[name][0], preset, ref_rgb, ref_meta, cold=not args.no_cold))
            print(format_rows(rows[-1:]).splitlines()[-1], flush=True)
    print("\nrenderer (table method, 1440x720, standard metric; warm = tables in memory, cached = reloaded from disk, "
          f"cold = baked first; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(format_rows(rows))
    print(f"\n(benchmark took {time.perf_counter() - t_start:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1, default=float)
    return 0
