"""``python -m halo_addon.bench reference``: build (or show) the cached reference maps."""

from __future__ import annotations

import time

from .measure import bench_dir
from .reference import full_reference_specs, get_reference, quick_reference_spec, resolution_check
from .scenes import build_scenes


def add_parser(subparsers):
    p = subparsers.add_parser("reference", help="build the benchmark's reference maps (cached)")
    p.add_argument("--scenes", default=None, help="comma-separated scene names (default: all)")
    p.add_argument("--rebuild", action="store_true", help="rebuild even if cached")
    p.add_argument("--quick", action="store_true", help="the CI reference (S2, 720x360) only")
    p.add_argument("--resolution-check", action="store_true",
                   help="also estimate each oriented reference's table-resolution error (a table twice as coarse)")
    p.set_defaults(func=run)


def select_scenes(text, available):
    """Scene names from a comma-separated list (None: all), refusing unknown ones."""
    if not text:
        return list(available)
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in available]
    if unknown:
        raise SystemExit(f"unknown scene(s) {', '.join(unknown)}; available: {', '.join(available)}")
    return names


def run(args):
    scenes = build_scenes()
    specs = {"S2": quick_reference_spec()} if args.quick else full_reference_specs()
    names = select_scenes(args.scenes, list(specs))
    print(f"references in {bench_dir()}")
    t0 = time.perf_counter()
    for name in names:
        _, meta = get_reference(specs[name], scenes, rebuild=args.rebuild)
        if args.resolution_check:
            meta = resolution_check(specs[name], scenes)
        print(f"{name}: {meta['setting_label']}; own error estimate {100 * meta['error_estimate']:.3f}% "
              f"({meta['error_estimate_metric']}); MC cross-check {100 * meta['mc_crosscheck_coarse']:.2f}% (coarse, "
              f"{meta['mc_rays_per_index']} rays/index)"
              + (f"; resolution term {100 * meta['resolution_check']['error']:.3f}%" if meta.get("resolution_check") else "")
              + (f"; {meta['independent']['summary']}" if meta.get("independent") else ""),
              flush=True)
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0
