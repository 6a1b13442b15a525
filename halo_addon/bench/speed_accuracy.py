"""``python -m halo_addon.bench speed-accuracy``: error against time for every method (issue 5 §1).

Per scene (S1–S6, DESIGN §4), in one run on one machine: ``table`` at several (table cell,
orientations) settings, ``paper`` on S5, ``montecarlo`` at several ray counts. Each point is
rendered at 1440×720 and scored at the standard metric against the scene's reference
(:mod:`.reference`). Time is the median of ≥ 3 runs; the first run is traced by tracemalloc
for the peak memory, with the solar disk's cached kernel dropped first so that it counts (numpy
reports its buffers; the tracing costs a few per cent on these array-heavy loops). The
process's CPU time (``cpu_s``, median) and the 1-minute load average are recorded beside the
wall time: on a shared machine they show how much of it was waiting. ``table`` points load
their tables before the runs (reported as ``tables_seconds``: disk reload, or a bake the first
time), so every run but the first is a warm render.

Monte Carlo beyond the ray counts run is extrapolated as N^−½ from the largest measured point,
its time as linear in N; those points are flagged ``extrapolated`` and drawn hollow and dashed.
The ratio against Monte Carlo at equal error interpolates the MC curve (log–log between
measured points, N^−½ beyond) at each table point's error (issue 5 §5).

Writes ``speed_accuracy.json``, ``speed_accuracy.png`` and ``speed_accuracy.md`` into ``--out``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time

import numpy as np

from ..core.maps import clear_kernel_cache
from .measure import DEFAULT_REPEATS, Setting, bench_dir, error, preload_tables, render_rgb, table_cache
from .reference import full_reference_specs, get_reference, quick_reference_spec
from .reference_cli import select_scenes
from .scenes import PAPER_SCENES, build_scenes, is_random_only, targets

#: Extrapolated Monte Carlo points: every factor 4 in rays up to this many (per index).
MC_EXTRAPOLATE_MAX_RAYS = 1 << 36
DEFAULT_OUT = os.path.join("out", "bench")
#: Log–log slope of the last two measured MC points above which N^−½ extrapolation is refused
#: (the MC error has reached a systematic difference to the reference; −½ is pure noise).
MC_SLOPE_VALID = -0.3


#: S6's thinner beam tiers (BEAM_TIERS with 1e-3 … 3e-3 at stride 4 and the faintest at 32 / 128):
#: against BEAM_TIERS at the 0.483 % point, 0.494 % (0.491 % on a second lattice offset)
#: for 0.84–0.97× the render's time (two sets of paired rounds on a noisy VM, 2026-12-25).
THIN_TIERS = ((1e-2, 1), (3e-3, 2), (1e-3, 4), (1e-4, 32), (0.0, 128))


def full_plan(name, scene):
    """The full run's settings for one scene (list of :class:`Setting`).

    Sized for a shared 2-core machine: S5's one-parameter laws get fewer settings, S6's 16
    wavelengths fewer rays per index.
    """
    if is_random_only(scene):
        table = [Setting("table", r, 1) for r in (4.0, 2.0, 1.0, 0.75, 0.65, 0.5)]
    elif scene.optics.spectral:
        # Orientations are split over the 16 wavelengths, at least 2^15 each (render_table).
        # The random columns' table cell ``random_table_resolution_deg`` costs nothing at render
        # time (their radial profile, cached): 0.5° as in the Final preset from 2026-12-22.
        r = dict(random_table_resolution_deg=0.5)
        cone = dict(integrator="cone", cone_kinds=("column",), **r)
        table = [Setting("table", 4.0, 1 << 19), Setting("table", 2.0, 1 << 19), Setting("table", 2.0, 1 << 21),
                 Setting("table", 1.0, 1 << 19, **r),  # Final
                 Setting("table", 1.0, 1 << 20, **r), Setting("table", 1.0, 1 << 21, **r),
                 # the cone for the columns (their lattice noise falls slowest), the lattice for the plates
                 # … at 8, 5 and 3 of the 16 wavelengths, the others interpolated in n
                 # (TableQuality.cone_wavelengths: the cone's cost is per wavelength; all 16 at
                 # 2^20 measured 0.515 % in 32.8 s on 2026-12-22, single-threaded)
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=8, **cone),
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, **cone),
                 Setting("table", 1.0, 1 << 19, cone_wavelengths=3, **cone),
                 Setting("table", 1.0, 1 << 21, cone_wavelengths=5, **cone),
                 # the plates' lattice on a finer table (TableQuality.lattice_table_resolution_deg:
                 # the lattice's cost is per orientation, not per cell), the columns' cone on 1°
                 # or 0.7° (its cost grows with the cells)
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5, **cone),
                 Setting("table", 1.0, 1 << 21, cone_wavelengths=5, lattice_table_resolution_deg=0.5, **cone),
                 Setting("table", 0.7, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5, **cone),
                 Setting("table", 0.7, 1 << 21, cone_wavelengths=5, lattice_table_resolution_deg=0.5, **cone),
                 # the lattice's wavelengths split its points equally (before 2026-12-24; now by
                 # their weight in the colour channels, TableQuality.wavelength_share_floor)
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         wavelength_share_floor=1.0, **cone),
                 # the random columns on 0.3° tables (their profile's cost does not depend on the cell)
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, random_table_resolution_deg=0.3)),
                 # the cone's smooth anchor kernels on coarser α grids (ConeSettings.alpha_band_tol;
                 # 2026-12-25: 0.478 → 0.480 %) …
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, cone_settings=(("alpha_band_tol", 0.01),))),
                 # … and with the columns' kernels blended 10× looser (ConeSettings.column_kernel_tol:
                 # they carry a fifth of the light; 39 → 20 anchor maps per node; 0.478 → 0.486 %
                 # alone), the random columns on 0.3°
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, random_table_resolution_deg=0.3,
                                cone_settings=(("alpha_band_tol", 0.01), ("column_kernel_tol", 0.01)))),
                 # the cone's polar grid twice as coarse each way (D 0.2°, α 0.5°: its maps, FFTs and
                 # fine-grid splat a quarter) and the time put into the plates' lattice
                 Setting("table", 1.0, 1 << 21, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, cone_settings=(("d_step_deg", 0.2), ("alpha_step_deg", 0.5)))),
                 # the columns' beams cut into parts twice as long along φ (ConeSettings.
                 # column_arc_target_deg 0.8: each part's α sweep collapsed to its centre; S6's map
                 # moves by 0.03 %, S3's 1° cone by 0.15 %; 2026-12-25: 0.478 → 0.482 % at 2^20 for
                 # 0.92× the time, eight paired rounds)
                 *(Setting("table", 1.0, n, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                           **dict(cone, cone_settings=(("column_arc_target_deg", 0.8),)))
                   for n in (1 << 20, 1 << 21)),
                 # … 1.2° long, on D rows of 0.125° (0.492 %; paired 0.89× the 0.8° point's time)
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, cone_settings=(("column_arc_target_deg", 1.2), ("d_step_deg", 0.125)))),
                 # both with the smooth anchor kernels on coarser α grids (alpha_band_tol 0.01;
                 # 2026-12-25, since every anchor map is a prefix of one block size: 0.483 % at
                 # 0.724× a column node's CPU, 0.494 % with the 1.2° parts on 0.125° rows)
                 *(Setting("table", 1.0, n, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                           **dict(cone, cone_settings=(("alpha_band_tol", 0.01), ("column_arc_target_deg", 0.8))))
                   for n in (1 << 20, 1 << 21)),
                 Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                         **dict(cone, cone_settings=(("alpha_band_tol", 0.01), ("column_arc_target_deg", 1.2),
                                                     ("d_step_deg", 0.125)))),
                 # every point above takes its splats' blur out with the disk (TableQuality.
                 # splat_deblur, 2026-12-25); the 0.483 % point without it, and on the 2× grid the
                 # deblur makes good enough for S6 (0.469 %, 0.85× the 3×'s time) …
                 *(Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5,
                           **dict(cone, cone_settings=(("alpha_band_tol", 0.01), ("column_arc_target_deg", 0.8))), **extra)
                   for extra in (dict(splat_deblur=False), dict(supersample=2))),
                 # … there with the 1.2° parts on 0.125° rows, and faint beams thinned further
                 # (BEAM_TIERS with 1e-3 … 3e-3 at stride 4: 0.84–0.97× the time, +0.011 %)
                 *(Setting("table", 1.0, 1 << 20, cone_wavelengths=5, lattice_table_resolution_deg=0.5, supersample=2,
                           **dict(cone, cone_settings=(("alpha_band_tol", 0.01), ("column_arc_target_deg", 1.2),
                                                       ("d_step_deg", 0.125))), **extra)
                   for extra in (dict(), dict(beam_tiers=THIN_TIERS)))]
    elif name in PAPER_SCENES:
        table = [Setting("table", 2.0, 1 << 16), Setting("table", 1.0, 1 << 18), Setting("table", 0.5, 1 << 20)]
    else:
        table = [Setting("table", 2.0, 1 << 16), Setting("table", 1.0, 1 << 18), Setting("table", 1.0, 1 << 19),
                 Setting("table", 0.5, 1 << 19), Setting("table", 0.5, 1 << 20),
                 # The references' own table resolution: this point's figure leaves out the
                 # 0.25° table's resolution error (0.5° against 0.25° is 0.18 % on S4).
                 Setting("table", 0.25, 1 << 20),
                 # the first-order exit directions of sessions before the exact ones
                 Setting("table", 1.0, 1 << 19, exit_model="linear"), Setting("table", 0.5, 1 << 19, exit_model="linear"),
                 # the map grid (TableQuality.supersample): the former 2× and the references' 4×
                 Setting("table", 0.5, 1 << 19, supersample=2), Setting("table", 0.5, 1 << 19, supersample=4),
                 # the splats' blur kept (TableQuality.splat_deblur, on by default since 2026-12-25)
                 Setting("table", 0.5, 1 << 19, splat_deblur=False)]
        if all(p.orientation.kind in ("plate", "column") for p in scene.populations):
            # The opt-in cone integration (no orientation count).
            table += [Setting("table", r, 1, integrator="cone") for r in (1.0, 0.7, 0.5)]
    if scene.optics.spectral:
        rays = (1 << 16, 1 << 18, 1 << 20)
    elif name in PAPER_SCENES:
        rays = (1 << 18, 1 << 20, 1 << 21)
    else:
        rays = (1 << 18, 1 << 20, 1 << 22)
    plan = table + [Setting("montecarlo", rays=r) for r in rays]
    if name in PAPER_SCENES:
        plan.append(Setting("paper"))
    return plan


def quick_plan():
    """CI: S2 at 720×360, coarse metric, tiny settings."""
    return [Setting("table", 4.0, 1 << 12), Setting("table", 2.0, 1 << 13),
            Setting("montecarlo", rays=1 << 14), Setting("montecarlo", rays=1 << 16)]


def measure_point(scene, setting, ref_rgb, metric, width, height, cache, repeats):
    """Time, peak memory and error of one setting (dict)."""
    import statistics
    import tracemalloc

    tables_s = preload_tables(scene, setting, cache) if setting.method == "table" else 0.0
    load = _load_average()
    # The first run builds the solar disk's kernel as a fresh process would (it is cached for
    # the others): every point's peak includes it, not only the scene's first point's.
    clear_kernel_cache()
    tracemalloc.start()
    c0, t0 = time.process_time(), time.perf_counter()
    rgb, info = render_rgb(scene, setting, width, height, cache=cache)
    times, cpu = [time.perf_counter() - t0], [time.process_time() - c0]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    for _ in range(max(0, int(repeats) - 1)):
        c0, t0 = time.process_time(), time.perf_counter()
        render_rgb(scene, setting, width, height, cache=cache)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    err = error(rgb, ref_rgb, scene, metric)
    point = {"label": setting.label(is_random_only(scene)), "method": setting.method, "setting": setting.as_dict(),
             "time_s": statistics.median(times), "times_s": times, "cpu_s": statistics.median(cpu),
             "peak_mib": peak / 2**20, "load_average_1min": load,
             "tables_seconds": tables_s, "error": err, "metric": metric, "extrapolated": False}
    if setting.method == "montecarlo":
        point["rays_per_s"] = info.get("rays_per_s")
    return point


TIME_KEYS = ("time_s", "cpu_s")


def mc_curve(points, time_key="time_s"):
    """Measured MC points sorted by rays: ``(rays (k,), time (k,), error (k,))``."""
    mc = sorted((p for p in points if p["method"] == "montecarlo" and not p["extrapolated"] and time_key in p),
                key=lambda p: p["setting"]["rays"])
    return (np.array([p["setting"]["rays"] for p in mc], dtype=float), np.array([p[time_key] for p in mc]),
            np.array([p["error"] for p in mc]))


def extrapolate_mc(points, down_to_error):
    """MC points beyond the largest measured one, error ∝ N^−½ and time ∝ N (flagged extrapolated).

    Both the wall time (``time_s``) and the CPU time (``cpu_s``, when measured) scale linearly.
    """
    rays, t, e = mc_curve(points)
    if rays.size == 0:
        return []
    _, cpu, _ = mc_curve(points, "cpu_s")
    out = []
    n = rays[-1] * 4
    while n <= MC_EXTRAPOLATE_MAX_RAYS:
        err = e[-1] * math.sqrt(rays[-1] / n)
        p = {"label": f"MC 2^{round(math.log2(n))} rays (extrapolated)", "method": "montecarlo",
             "setting": {"method": "montecarlo", "rays": int(n)}, "time_s": float(t[-1] * n / rays[-1]),
             "error": float(err), "extrapolated": True}
        if cpu.size == rays.size:
            p["cpu_s"] = float(cpu[-1] * n / rays[-1])
        out.append(p)
        if err < down_to_error:
            break
        n *= 4
    return out


def mc_time_at_error(points, target_error, time_key="time_s"):
    """MC time reaching ``target_error``: ``(seconds, extrapolated)`` (None if no MC points)."""
    rays, t, e = mc_curve(points, time_key)
    if rays.size == 0 or not target_error > 0:
        return None, False
    if target_error < e.min():
        k = int(np.argmin(e))
        return float(t[k] * (e[k] / target_error) ** 2), True
    if target_error >= e[0]:
        return float(t[0] * (e[0] / target_error) ** 2), target_error > e[0]
    # log–log interpolation between the bracketing measured points (errors fall with rays).
    order = np.argsort(e)
    le, lt = np.log(e[order]), np.log(t[order])
    return float(np.exp(np.interp(math.log(target_error), le, lt))), False


def ratios(points):
    """Per table point: MC time at equal error over the table's time (wall, and CPU when measured)."""
    out = []
    for p in points:
        if p["method"] != "table":
            continue
        t_mc, extrap = mc_time_at_error(points, p["error"])
        if t_mc is None:
            continue
        r = {"label": p["label"], "error": p["error"], "time_s": p["time_s"], "mc_time_s": t_mc,
             "mc_extrapolated": extrap, "ratio": t_mc / p["time_s"]}
        cpu_mc, _ = mc_time_at_error(points, p["error"], "cpu_s")
        if cpu_mc is not None and p.get("cpu_s"):
            r.update({"cpu_s": p["cpu_s"], "mc_cpu_s": cpu_mc, "ratio_cpu": cpu_mc / p["cpu_s"]})
        out.append(r)
    return out


def refresh(doc, root=None):
    """Recompute the derived entries (extrapolated MC points, ratios) of every scene from its points.

    A reference sidecar updated since the run (e.g. by ``reference --resolution-check``) replaces
    the copy in the document.
    """
    from .reference import meta_path

    for s in doc["scenes"].values():
        ref = s.get("reference", {})
        path = meta_path(ref.get("scene", ""), ref.get("key", ""), s.get("bench_dir", root)) if ref.get("key") else None
        if path and os.path.exists(path):
            with open(path) as f:
                s["reference"] = json.load(f)
        best = min(p["error"] for p in s["points"] if p["method"] == "table")
        s["mc_extrapolated"] = extrapolate_mc(s["points"], best / 2)
        rays, _, e = mc_curve(s["points"])
        s["mc_slope"] = float(np.log(e[-1] / e[-2]) / np.log(rays[-1] / rays[-2])) if rays.size >= 2 else None
        s["mc_extrapolation_valid"] = s["mc_slope"] is None or s["mc_slope"] < MC_SLOPE_VALID
        s["ratios"] = ratios(s["points"])
    return doc


def _load_average():
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def machine_info():
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": sys.version.split()[0], "numpy": np.__version__,
            "platform": platform.platform(), "load_average_at_start": load, "code": code_version()}


def code_version():
    """Git HEAD of the package's checkout and the core files that differ from it (the renderer in use).

    ``$HALO_BENCH_CODE_VERSION`` overrides it (a run from an exported snapshot of a commit).
    """
    import subprocess

    if os.environ.get("HALO_BENCH_CODE_VERSION"):
        return {"head": os.environ["HALO_BENCH_CODE_VERSION"], "modified_core_files": []}
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "halo_addon/core"], cwd=root, capture_output=True,
                               text=True, timeout=10).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return None
    return {"head": head, "modified_core_files": [line[3:] for line in dirty if line.strip()]}


def run_benchmark(names, quick=False, repeats=DEFAULT_REPEATS, log=print, out_dir=DEFAULT_OUT):
    """Run the speed–accuracy benchmark; returns the JSON document (also written to ``out_dir``)."""
    started = time.time()
    t_start = time.perf_counter()
    scenes = build_scenes()
    specs = {"S2": quick_reference_spec()} if quick else full_reference_specs()
    cache = table_cache()
    doc = {"command": "python -m halo_addon.bench speed-accuracy" + (" --quick" if quick else ""),
           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)), "machine": machine_info(),
           "quick": bool(quick), "repeats": int(repeats), "scenes": {}}
    os.makedirs(out_dir, exist_ok=True)
    for name in names:
        scene, description = scenes[name]
        spec = specs[name]
        metric = "standard" if spec.height % 720 == 0 else "coarse"
        ref_rgb, ref_meta = get_reference(spec, scenes, log=log)
        plan = quick_plan() if quick else full_plan(name, scene)
        log(f"[{name}] {description}: {len(plan)} settings, {metric} metric at {spec.width}x{spec.height}")
        points = []
        for setting in plan:
            p = measure_point(scene, setting, ref_rgb, metric, spec.width, spec.height, cache, repeats)
            points.append(p)
            log(f"[{name}]   {p['label']:<24} {p['time_s']:9.3f} s (cpu {p['cpu_s']:8.3f} s, load {p['load_average_1min']:.1f}) "
                f"{p['peak_mib']:6.0f} MiB  error {100 * p['error']:8.3f}%")
        doc["scenes"][name] = {"description": description, "targets": targets(name), "metric": metric,
                               "code": doc["machine"]["code"], "bench_dir": bench_dir(),
                               "size": [spec.width, spec.height], "reference": ref_meta, "points": points}
        refresh(doc, bench_dir())
        doc["elapsed_s"] = time.perf_counter() - t_start
        write_outputs(doc, out_dir, chart=True)
    doc["elapsed_s"] = time.perf_counter() - t_start
    write_outputs(doc, out_dir, chart=True)
    return doc


def write_outputs(doc, out_dir, chart=False):
    """JSON and markdown always; the PNG chart when ``chart``."""
    with open(os.path.join(out_dir, "speed_accuracy.json"), "w") as f:
        json.dump(doc, f, indent=1, default=float)
    with open(os.path.join(out_dir, "speed_accuracy.md"), "w") as f:
        f.write(markdown(doc))
    if chart:
        from .chart import write_chart

        write_chart(doc, os.path.join(out_dir, "speed_accuracy.png"))
        write_chart(doc, os.path.join(out_dir, "speed_accuracy_cpu.png"), time_key="cpu_s")


def _pct(x):
    return f"{100 * x:.3g}%"


def markdown(doc):
    """The results as a markdown table (one row per point, extrapolated MC rows marked)."""
    m = doc["machine"]
    lines = [f"Speed against accuracy ({'quick CI run' if doc.get('quick') else 'full run'}, "
             f"{doc['started_utc']}, {m['cores']} cores {m['cpu']}, load {m.get('load_average_at_start')}; "
             f"time = median of {doc['repeats']} runs; took {doc.get('elapsed_s', 0):.0f} s)", ""]
    for part in doc.get("parts", []):
        code = part.get("code") or {}
        lines.append(f"- part started {part['started_utc']} ({', '.join(part['scenes'])}): code {code.get('head', '?')}"
                     + (f", modified: {', '.join(code['modified_core_files'])}" if code.get("modified_core_files") else "")
                     + f", {part.get('elapsed_s') or 0:.0f} s")
    if doc.get("parts"):
        lines.append("")
    lines += ["| scene | method | setting | time s | CPU s | peak MiB | error | vs MC at equal error |",
              "|---|---|---|---|---|---|---|---|"]
    for name, s in doc["scenes"].items():
        ratio_by_label = {r["label"]: r for r in s["ratios"]}
        for p in s["points"] + s["mc_extrapolated"]:
            r = ratio_by_label.get(p["label"])
            rtxt = ""
            if r:
                rtxt = f"{r['ratio']:.0f}× wall" + (f", {r['ratio_cpu']:.0f}× CPU" if "ratio_cpu" in r else "")
                rtxt += " (MC extrap.)" if r["mc_extrapolated"] else ""
                rtxt += " — not meaningful, see note" if not s.get("mc_extrapolation_valid", True) else ""
            mem = f"{p['peak_mib']:.0f}" if "peak_mib" in p else "—"
            cpu = f"{p['cpu_s']:.3g}" if "cpu_s" in p else "—"
            setting = p["label"] + (" *" if p["extrapolated"] else "")
            lines.append(f"| {name} | {p['method']} | {setting} | {p['time_s']:.3g} | {cpu} | {mem} | {_pct(p['error'])} | {rtxt} |")
    for name, s in doc["scenes"].items():
        if not s.get("mc_extrapolation_valid", True):
            lines.append(f"- **{name}**: Monte Carlo error falls as N^{s['mc_slope']:.2f}, not N^−½, over its last two ray counts: "
                         "it has met a systematic difference to the reference, so its extrapolated points and the "
                         "ratios at equal error are not meaningful for this scene.")
    lines += ["", f"Error: relative L1 at the {'standard' if not doc.get('quick') else 'coarse'} metric (DESIGN §4) "
              "against each scene's reference; * = Monte Carlo extrapolated as N^−½ from the largest measured point.", "",
              "| scene | reference | own error: orientations | own error: table resolution | MC cross-check (coarse) | independent tracer | targets |",
              "|---|---|---|---|---|---|---|"]
    for name, s in doc["scenes"].items():
        ref = s["reference"]
        ind = ref.get("independent")
        t = s["targets"].get("speed_accuracy")
        ttxt = f"≤ {_pct(t[0])} in ≤ {t[1]:g} s, ≥ {t[2]:g}× MC" if t else "paper's error floor"
        own = f"{_pct(ref['error_estimate'])} ({ref['error_estimate_metric']})"
        res = ref.get("resolution_check")
        if ref["check_setting"].get("orientations") == ref["setting"].get("orientations"):
            otxt, rtxt = "—", f"{own}, {ref['check_setting']['table_resolution_deg']:g}° vs it"
        elif res:
            otxt, rtxt = own, f"{_pct(res['error'])} ({res['metric']}), {res['setting']['table_resolution_deg']:g}° vs it"
        else:
            otxt, rtxt = own, "not measured"
        lines.append(f"| {name} | {ref['setting_label']} | {otxt} | {rtxt} | "
                     f"{_pct(ref['mc_crosscheck_coarse'])} ({ref['mc_rays_per_index']} rays) | "
                     f"{ind['summary'] if ind else '—'} | {ttxt} |")
    return "\n".join(lines) + "\n"


def add_parser(subparsers):
    p = subparsers.add_parser("speed-accuracy", help="error vs time of every method on S1–S6 (issue 5 §1)")
    p.add_argument("--quick", action="store_true", help="CI mode: S2 only, 720x360, coarse metric, tiny settings (< 60 s)")
    p.add_argument("--scenes", default=None, help="comma-separated scene names (default: all)")
    p.add_argument("--repeats", type=int, default=DEFAULT_REPEATS, help="runs per point (median; ≥ 3)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output folder for JSON, PNG and markdown")
    p.add_argument("--from-json", default=None, metavar="PATH",
                   help="run nothing: recompute ratios and extrapolations of finished runs' JSON (comma-separated "
                        "files are merged, scenes in order) and rewrite JSON/PNG/markdown into --out")
    p.set_defaults(func=run)


def merge_documents(paths):
    """One document from the JSON of several runs (scenes in order; each scene keeps its run's code version).

    The machine block is the first run's; ``parts`` lists every run's start, command and code.
    """
    docs = []
    for path in paths:
        with open(path) as f:
            docs.append(json.load(f))
    doc = dict(docs[0])
    doc["scenes"] = {}
    doc["parts"] = [{"started_utc": d["started_utc"], "command": d["command"], "elapsed_s": d.get("elapsed_s"),
                     "code": d["machine"].get("code"), "scenes": list(d["scenes"])} for d in docs]
    doc["elapsed_s"] = sum(d.get("elapsed_s", 0.0) for d in docs)
    for i, d in enumerate(docs):
        for name, scene in d["scenes"].items():
            scene.setdefault("code", d["machine"].get("code"))
            scene.setdefault("started_utc", d["started_utc"])
            scene["part"] = i
            doc["scenes"][name] = scene
    order = list(build_scenes())  # the DESIGN §4 order, whatever order the runs came in
    doc["scenes"] = {k: doc["scenes"][k] for k in sorted(doc["scenes"], key=lambda k: order.index(k) if k in order else len(order))}
    for i, part in enumerate(doc["parts"]):
        part["scenes"] = [n for n, sc in doc["scenes"].items() if sc["part"] == i]
    return doc


def print_ratios(doc):
    for name, s in doc["scenes"].items():
        if not s.get("mc_extrapolation_valid", True):
            print(f"[{name}] WARNING: MC error falls as N^{s['mc_slope']:.2f} (not N^-1/2): systematic difference to the "
                  "reference; extrapolation and ratios below are not meaningful")
        for r in s["ratios"]:
            cpu = f"; CPU {r['cpu_s']:.3g} s vs MC {r['mc_cpu_s']:.3g} s → {r['ratio_cpu']:.0f}×" if "ratio_cpu" in r else ""
            print(f"[{name}] {r['label']}: error {_pct(r['error'])} in {r['time_s']:.3g} s; MC needs {r['mc_time_s']:.3g} s "
                  f"{'(extrapolated) ' if r['mc_extrapolated'] else ''}→ {r['ratio']:.0f}× (wall){cpu}")
        paper = [p for p in s["points"] if p["method"] == "paper"]
        for p in paper:
            print(f"[{name}] paper method's error floor against full physics: {_pct(p['error'])} in {p['time_s']:.3g} s")


def run(args):
    if args.from_json:
        doc = refresh(merge_documents(args.from_json.split(",")), bench_dir())
        os.makedirs(args.out, exist_ok=True)
        write_outputs(doc, args.out, chart=True)
        print_ratios(doc)
        print(f"rewrote {os.path.join(args.out, 'speed_accuracy.json')}, .png, _cpu.png, .md from {args.from_json}")
        return 0
    if args.repeats < 3:
        print("--repeats must be >= 3 (DESIGN §4: median of at least 3 runs)", file=sys.stderr)
        return 2
    available = ["S2"] if args.quick else list(build_scenes())
    names = select_scenes(args.scenes, available)
    print(f"speed-accuracy: scenes {', '.join(names)}; references in {bench_dir()}; output in {args.out}", flush=True)
    doc = run_benchmark(names, quick=args.quick, repeats=args.repeats,
                        log=lambda s: print(s, flush=True), out_dir=args.out)
    print_ratios(doc)
    print(f"wrote {os.path.join(args.out, 'speed_accuracy.json')}, .png, .md; took {doc['elapsed_s']:.0f} s")
    return 0
