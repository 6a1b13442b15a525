"""Reproduce the set-up of Furuta et al. (2011) Figs. 10–12 with the `paper` and `table` methods.

Eye at the origin looking +Y (up +Z), pinhole, FOV 100°, 200 × 200 pixels, n = 1.31, light
travelling along (0, −1, 0) so the sun sits at the image centre (elevation 0, azimuth 0:
``sun_dir = +Y``). Crystals: orientation ``axes`` with ξy = ξz = 0 and ξx uniform (Fig. 10),
normal σ = 1.0 rad (Fig. 11) and normal σ = 0.5 rad (Fig. 12).

Writes into ``--out`` (default ``examples/out/paper``):

- ``<case>_<method>.png`` — tone-mapped image (the paper's Fig. 10 (b));
- ``<case>_<method>_zoom.png`` — the streak above the sun, enlarged (Fig. 10 (c));
- ``<case>_profile.png`` — intensity against angular distance from the sun along the
  streak above the sun, both methods (Figs. 10 (d), 11 (c), 12 (c));
- ``profiles.npz`` and ``profiles.json`` — the profiles and summary numbers, for tests.

Run: ``.venv/bin/python examples/paper_figures.py [--out DIR] [--methods paper,table[,montecarlo]]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from halo_addon.core.png import tonemap_preview, write_png  # noqa: E402
from halo_addon.core.projection import PinholeProjection  # noqa: E402
from halo_addon.core.scene import AxisLaw, Optics, Orientation, Population, Scene, Sun  # noqa: E402

FOV_DEG = 100.0
SIZE_PX = 200
N_ICE = 1.31
#: The paper gives no crystal shape; columns (its "column 型") of aspect 2 for the table method.
DEFAULT_ASPECT = 2.0
#: Profile bins, degrees of angular distance from the sun.
BIN_DEG = 0.5
#: Columns either side of the sun's vertical summed into the streak profile (the streak is
#: 1–2 pixels wide; the margin catches the solar-disk blur).
STREAK_HALF_WIDTH_PX = 5
CASES = (
    ("uniform", AxisLaw("uniform"), "Fig. 10: xi_x uniform"),
    ("normal_sigma1.0", AxisLaw("normal", 0.0, 1.0), "Fig. 11: xi_x normal, sigma 1.0 rad"),
    ("normal_sigma0.5", AxisLaw("normal", 0.0, 0.5), "Fig. 12: xi_x normal, sigma 0.5 rad"),
)
METHODS = ("paper", "table")
#: Optional extra: the brute-force baseline (full physics), for comparison in the plots.
OPTIONAL_METHODS = ("montecarlo",)
DEFAULT_RAYS = 2_000_000


def paper_projection():
    """The paper's camera: looking +Y, up +Z, FOV 100°, 200 × 200."""
    return PinholeProjection([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], math.radians(FOV_DEG), SIZE_PX, SIZE_PX)


def paper_scene(law_x, aspect=DEFAULT_ASPECT):
    """The paper's crystals: ``axes`` with ξy = ξz = 0 fixed and the given law of ξx."""
    fixed = AxisLaw("normal", 0.0, 0.0)
    population = Population(aspect, Orientation("axes", axes=(law_x, fixed, fixed)), 1.0)
    return Scene(sun=Sun(0.0, 0.0), populations=(population,), optics=Optics(refractive_index=N_ICE))


def render(method, scene, projection, rays=DEFAULT_RAYS):
    """One monochrome map (H, W) in 1/sr, or None with a message if the method is missing."""
    if method == "paper":
        from halo_addon.core.paper import render_paper

        return np.asarray(render_paper(scene, projection, [N_ICE]).maps[0], dtype=float)
    from halo_addon.core.render import MethodUnavailableError, render_scene

    try:
        result = render_scene(scene, method=method, projection=projection, rays=rays if method == "montecarlo" else None)
    except MethodUnavailableError as exc:
        print(f"skipping method {method!r}: {exc}")
        return None
    return np.asarray(result.rgb[..., 0], dtype=float)


def streak_profile(image, projection, above=True):
    """Power per degree along the vertical through the sun, per pixel row.

    Returns ``(edges_deg (R, 2), power_per_deg (R,))``: each row's angular extent from the
    sun along the image's vertical centre line (inner, outer) and the power (map × solid
    angle) of the columns within :data:`STREAK_HALF_WIDTH_PX` of the centre divided by that
    extent.
    """
    H, W = image.shape
    c0 = W // 2
    cols = slice(c0 - STREAK_HALF_WIDTH_PX, c0 + STREAK_HALF_WIDTH_PX)
    power = (image * projection.solid_angles())[:, cols].sum(axis=1)
    b = (0.5 * H - np.arange(H + 1)) * projection.pitch  # image-plane height of the row edges
    ang = np.degrees(np.arctan(np.abs(b)))
    if above:
        rows = np.arange(H // 2)[::-1]  # nearest the sun first
        edges = np.stack([ang[rows + 1], ang[rows]], axis=1)
    else:
        rows = np.arange(H // 2, H)
        edges = np.stack([ang[rows], ang[rows + 1]], axis=1)
    return edges, power[rows] / (edges[:, 1] - edges[:, 0])


def binned_profile(edges, density, bin_deg=BIN_DEG, max_deg=50.0):
    """Re-bin a row profile into ``bin_deg`` bins, spreading each row's power over its extent."""
    bins = np.arange(0.0, max_deg + bin_deg, bin_deg)
    lo = np.maximum(edges[:, 0][:, None], bins[None, :-1])
    hi = np.minimum(edges[:, 1][:, None], bins[None, 1:])
    overlap = np.clip(hi - lo, 0.0, None)
    power = (density[:, None] * overlap).sum(axis=0)
    return bins, power / bin_deg


def summarise(edges, density, bins, binned):
    centres = edges.mean(axis=1)
    lit = density > 0.0
    return {
        "peak_deg": float(centres[int(np.argmax(density))]),
        "peak_bin_deg": float(0.5 * (bins[:-1] + bins[1:])[int(np.argmax(binned))]),
        "innermost_lit_row_centre_deg": float(centres[lit].min()) if lit.any() else None,
        "streak_power": float(np.sum(density * (edges[:, 1] - edges[:, 0]))),
    }


def _write_images(path_stem, image):
    """The tone-mapped image and a 6× enlargement of the streak above the sun (Fig. 10 (c))."""
    rgb8 = tonemap_preview(np.repeat(image[..., None], 3, axis=-1).astype(np.float32))
    write_png(path_stem + ".png", rgb8)
    H, W = image.shape
    crop = rgb8[: H // 2, W // 2 - 10 : W // 2 + 10]
    write_png(path_stem + "_zoom.png", np.repeat(np.repeat(crop, 6, axis=0), 6, axis=1))


def _plot(path, title, curves):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_log) = plt.subplots(1, 2, figsize=(10, 3.6), dpi=100)
    for label, edges, density in curves:
        peak = density.max() if density.max() > 0 else 1.0
        ax.step(edges[:, 0], density / peak, where="post", label=label)
        ax_log.step(edges[:, 0], np.where(density > 0, density, np.nan), where="post", label=label)
    for a in (ax, ax_log):
        a.axvline(21.84, color="grey", lw=0.8, ls=":", label="21.84° (minimum deviation)")
        a.set_xlim(15, 48)
        a.set_xlabel("angular distance above the sun, degrees")
    ax.set_ylabel("power per degree / peak")
    ax_log.set_yscale("log")
    ax_log.set_ylabel("power per degree (fraction of sunlight)")
    ax.set_title(title, fontsize=10)
    ax_log.set_title("same, absolute (phase function × solid angle)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "paper"))
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of paper,table,montecarlo")
    parser.add_argument("--rays", type=int, default=DEFAULT_RAYS, help="Monte Carlo rays (montecarlo only)")
    parser.add_argument("--aspect", type=float, default=DEFAULT_ASPECT, help="column aspect for the table method")
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in METHODS + OPTIONAL_METHODS:
            parser.error(f"unknown method {m!r}")
    os.makedirs(args.out, exist_ok=True)
    projection = paper_projection()
    arrays = {}
    summary = {"set_up": {"fov_deg": FOV_DEG, "size_px": SIZE_PX, "n": N_ICE, "aspect": args.aspect, "bin_deg": BIN_DEG}, "cases": {}}
    for case, law, title in CASES:
        scene = paper_scene(law, args.aspect)
        curves = []
        summary["cases"][case] = {}
        for method in methods:
            t0 = time.perf_counter()
            image = render(method, scene, projection, args.rays)
            seconds = time.perf_counter() - t0
            if image is None:
                continue
            _write_images(os.path.join(args.out, f"{case}_{method}"), image)
            entry = {"seconds": seconds, "integral": float(np.sum(image * projection.solid_angles()))}
            for side in ("above", "below"):
                edges, density = streak_profile(image, projection, above=(side == "above"))
                bins, binned = binned_profile(edges, density)
                arrays[f"{case}/{method}/{side}/row_edges_deg"] = edges
                arrays[f"{case}/{method}/{side}/row_power_per_deg"] = density
                arrays[f"{case}/{method}/{side}/bin_edges_deg"] = bins
                arrays[f"{case}/{method}/{side}/bin_power_per_deg"] = binned
                entry[side] = summarise(edges, density, bins, binned)
                if side == "above":
                    curves.append((method, edges, density))
            summary["cases"][case][method] = entry
            print(f"{case:16s} {method:6s} {seconds:6.2f} s  peak {entry['above']['peak_deg']:.2f}°  innermost lit row {entry['above']['innermost_lit_row_centre_deg']}°")
        if curves:
            _plot(os.path.join(args.out, f"{case}_profile.png"), title, curves)
    np.savez(os.path.join(args.out, "profiles.npz"), **arrays)
    with open(os.path.join(args.out, "profiles.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
