"""Print the evidence behind the README section "Where each method fails".

Run from the project root::

    .venv/bin/python examples/stability_report.py [--cache DIR]

Tables are baked into ``DIR`` (default: a temporary folder, so about 3 minutes on 2 cores the
first time). Every figure states its metric; "coarse" is DESIGN §4's coarse metric (0.5° blur,
1° bins, 2° around the sun excluded). Expected values are closed forms, exact tracer
quadratures or ``montecarlo`` under the same law.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from halo_addon.core import render_table  # noqa: E402
from halo_addon.core.beams import direction_from_angles, trace_beams  # noqa: E402
from halo_addon.core.conventions import sun_direction  # noqa: E402
from halo_addon.core.maps import bin_equirect  # noqa: E402
from halo_addon.core.metrics import relative_l1  # noqa: E402
from halo_addon.core.projection import EquirectProjection  # noqa: E402
from halo_addon.core.render import render_scene  # noqa: E402
from halo_addon.core.render_table import TableQuality, random_profile  # noqa: E402
from halo_addon.core.scene import AxisLaw, Optics, Orientation, Population, Scene, Sun  # noqa: E402
from halo_addon.core.table2d import APEX_90_RAD, entry_limit_rad, minimum_deviation_rad  # noqa: E402
from halo_addon.core.table3d import TableCache, TableSpec  # noqa: E402

N_ICE = 1.31
AZ = math.radians(90.0)


def scene(h_deg, pop, disk_deg=0.53, path_filter=None, max_internal=None):
    return Scene(Sun(math.radians(h_deg), AZ, math.radians(disk_deg)), (pop,), Optics(N_ICE),
                 max_internal=max_internal, path_filter=path_filter)


def plate(sigma_deg, aspect=0.2):
    return Population(aspect, Orientation("plate", math.radians(sigma_deg)))


def table(sc, size=(720, 360), res_deg=2.0, orientations=1 << 16):
    return render_scene(sc, "table", *size, quality=TableQuality("report", res_deg, orientations))


def energy(res):
    h, w = res.rgb.shape[:2]
    return float(np.sum(res.rgb[..., 1].astype(float) * EquirectProjection(w, h).solid_angles())) + res.forward_fraction


def sun_of(sc):
    return sun_direction(sc.sun.elevation_rad, sc.sun.azimuth_rad)


def montecarlo_noise():
    print("\n## montecarlo: noise against rays (S2 plates, 720×360, coarse metric)")
    sc = scene(20.0, plate(1.0))
    s = sun_of(sc)
    for rays in (1 << 18, 1 << 20, 1 << 21):
        t = time.perf_counter()
        a = render_scene(sc, "montecarlo", 720, 360, rays=rays, seed=1)
        dt = time.perf_counter() - t
        b = render_scene(sc, "montecarlo", 720, 360, rays=rays, seed=2)
        # two independent maps: their L1 difference is about √2 × each one's error
        err = relative_l1(a.rgb, b.rgb, s, "coarse") / math.sqrt(2.0)
        print(f"  {rays:>8d} rays: error ≈ {err:.4f}  ({dt:.1f} s, {rays / dt / 1e3:.0f} k rays/s)")


def caustic(cache):
    print("\n## table: 22° caustic of random columns (aspect 1, 60° path, profile step 0.005°)")
    d22 = float(minimum_deviation_rad(N_ICE))
    for res_deg in (2.0, 1.0, 0.5):
        tab, _ = cache.get(TableSpec(1.0, N_ICE, res_deg, max_internal=0))
        edges, mass, _ = random_profile(tab, ("60",))
        c = 0.5 * (edges[:-1] + edges[1:])
        near = mass[(c > d22 - math.radians(0.5)) & (c < d22 + math.radians(1.0))].sum()
        inside = mass[c < d22 - math.radians(0.05)].sum() / mass.sum()
        first = math.degrees(c[np.nonzero(mass > 0)[0][0]])
        print(f"  {res_deg:3.1f}° cells: mass in [D_min − 0.5°, D_min + 1°] {near:.6f}; "
              f"share inside D_min − 0.05°: {inside:.1e} (first light at {first:.2f}°)")


def cza_edge():
    print("\n## table: circumzenithal arc at its TIR edge (plates σ 0, point sun, '90' class power)")
    limit = math.degrees(float(entry_limit_rad(N_ICE, APEX_90_RAD)))
    print(f"  arc exists for sun < {90.0 - limit:.2f}°")
    hs = np.arange(30.0, 34.01, 0.2)
    phi = np.radians(np.linspace(0.0, 30.0, 1201))
    exact = []
    for h in hs:
        s = direction_from_angles(np.full(phi.size, math.radians(90.0 - h)), phi)
        r = trace_beams(0.2, N_ICE, s, max_internal=0, prune_tol=0.0)
        b = r.beams
        sel = (b.length == 2) & (b.entry_face == 6) & (b.exit_face < 6)
        p = np.bincount(b.source[sel], weights=b.power[sel], minlength=phi.size)
        exact.append(np.trapz(r.cross_section * p, phi) / np.trapz(r.cross_section, phi))
    exact = np.array(exact)
    proj = EquirectProjection(360, 180)
    om = proj.solid_angles()
    for res_deg in (2.0, 1.0, 0.5):
        got = np.array([float(np.sum(render_table.render_table(
            scene(h, plate(0.0), 0.0, ("90",), 0), proj, [N_ICE], quality=TableQuality("r", res_deg, 1 << 11)).maps[0] * om))
            for h in hs])
        err = np.abs(got - exact)
        k = int(np.argmax(err))
        jump = np.max(np.abs(np.diff(got)))
        leak = hs[got > 0].max()
        print(f"  {res_deg:3.1f}° cells: max |error| {err[k]:.4f} at sun {hs[k]:.1f}° (exact {exact[k]:.4f}); "
              f"largest step between 0.2° suns {jump:.4f} (exact {np.max(np.abs(np.diff(exact))):.4f}); last light at {leak:.1f}°")


def tilt():
    print("\n## table: tilt σ on a 2° table (plates aspect 0.2, coarse metric)")
    for h in (20.0, 31.0):
        m0 = table(scene(h, plate(0.0)), orientations=1 << 15).rgb
        m1 = table(scene(h, plate(0.01)), orientations=1 << 15)
        warn = [w for w in m1.info.get("warnings", [])]
        print(f"  sun {h:4.1f}° (θ = {90 - h:.0f}°): σ 0.01° vs σ 0: {relative_l1(m1.rgb, m0, sun_of(scene(h, plate(0))), 'coarse'):.4f}; warnings: {warn or 'none'}")
    sc = scene(20.0, plate(0.01))
    s = sun_of(sc)
    mc = render_scene(sc, "montecarlo", 720, 360, rays=2_000_000, seed=3).rgb
    for size in ((720, 360), (1440, 720)):
        t = table(sc, size=size).rgb
        t = bin_equirect(t, size[0] // 720) if size[0] > 720 else t
        print(f"  sun 20°, σ 0.01°, table rendered at {size[0]}×{size[1]} (binned to 720×360) vs montecarlo 2 M: {relative_l1(t, mc, s, 'coarse'):.4f}")
    sc = scene(20.0, plate(60.0))
    mc = render_scene(sc, "montecarlo", 720, 360, rays=2_000_000, seed=3).rgb
    for n in (1 << 16, 1 << 17, 1 << 18):
        t0 = time.perf_counter()
        t = table(sc, orientations=n).rgb
        print(f"  σ 60°, {n} orientations ({time.perf_counter() - t0:.1f} s) vs montecarlo 2 M: {relative_l1(t, mc, sun_of(sc), 'coarse'):.4f}")


def energies():
    print("\n## energy: ∫p dΩ + forward (should be 1 − truncated − pruned ≈ 0.999)")
    for h in (0.0, 10.0, 20.0):
        for res_deg in (2.0, 1.0):
            r = table(scene(h, plate(1.0), 0.0), size=(360, 180), res_deg=res_deg, orientations=1 << 14)
            print(f"  table plates σ 1°, sun {h:4.1f}°, {res_deg}° cells: {energy(r):.5f}")
    m = render_scene(scene(0.0, plate(1.0), 0.0), "montecarlo", 360, 180, rays=200_000)
    print(f"  montecarlo plates σ 1°, sun 0°: {energy(m):.5f}")
    for size in ((360, 180), (720, 360), (1440, 720)):
        for h in (20.0, 90.0):
            r = table(scene(h, Population(1.0, Orientation("random")), 0.0), size=size, orientations=1)
            print(f"  table random columns, sun {h:4.1f}°, {size[0]}×{size[1]}: {energy(r):.5f}")


def paper_floor():
    print("\n## paper: error floor against full physics (S5 set-up, aspect 2, sun ⟂ c-axis, 1440×720)")
    fixed = AxisLaw("normal", 0.0, 0.0)
    sc = Scene(Sun(0.0, 0.0, math.radians(0.53)), (Population(2.0, Orientation("axes", 0.0, (AxisLaw("uniform"), fixed, fixed))),), Optics(N_ICE))
    s = sun_of(sc)
    p = render_scene(sc, "paper", 1440, 720)
    full = table(sc, size=(1440, 720), res_deg=1.0, orientations=1 << 18)
    only60 = table(Scene(sc.sun, sc.populations, sc.optics, path_filter=("60",)), size=(1440, 720), res_deg=1.0, orientations=1 << 18)
    ip, i60 = energy(p), energy(only60) - only60.forward_fraction
    print(f"  path-b power: paper {ip:.4f} (1 − sin ω_lim), full physics 60° path {i60:.4f}")
    print(f"  coarse L1 paper vs table (all paths) {relative_l1(p.rgb, full.rgb, s, 'coarse'):.3f}; vs the 60° path "
          f"{relative_l1(p.rgb, only60.rgb, s, 'coarse'):.3f}; shape only (rescaled to equal power) "
          f"{relative_l1(p.rgb * (i60 / ip), only60.rgb, s, 'coarse'):.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=None, help="table cache folder (default: a temporary one)")
    args = ap.parse_args()
    root = args.cache or tempfile.mkdtemp(prefix="halo_stability_")
    cache = TableCache(root)
    render_table._DEFAULT_CACHE = cache
    t0 = time.perf_counter()
    caustic(cache)
    cza_edge()
    tilt()
    energies()
    paper_floor()
    montecarlo_noise()
    print(f"\n(total {time.perf_counter() - t0:.0f} s; tables in {root})")


if __name__ == "__main__":
    main()
