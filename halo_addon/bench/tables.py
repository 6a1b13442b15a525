"""``python -m halo_addon.bench tables``: 3-D table bake time, size, reload time; tracer throughput.

Issue 2 §5. Targets on the project's 2-core machine: a 0.25° table with default reflections and
one wavelength baked in ≤ 10 s, reloaded from the cache in ≤ 0.5 s. Bakes are fresh (no cache);
the reload is :func:`~halo_addon.core.table3d.load_table` of the EXR just written, median of 3,
both in the benchmark's process and in fresh processes (what a new Blender session pays: on
this virtual machine memory a process has never touched is slow to fault in, so a first
reload can take twice the warm one). Throughput is :func:`~halo_addon.core.beams.trace_beams`
in one process on directions spread evenly (by solid angle, an R2 lattice) over the D6h
fundamental domain. Every time is reported as wall and CPU seconds (bakes: CPU of this
process and its worker processes), with the load average: the machine is shared.
"""

from __future__ import annotations

import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..core.beams import direction_from_angles, trace_beams
from ..core.exr_io import COMPRESSIONS
from ..core.table3d import TABLE_COMPRESSION, TABLE_FORMAT_VERSION, TABLE_PRUNE_TOL, TableSpec, bake_table, load_table, save_table

BAKE_TARGET_S = 10.0
RELOAD_TARGET_S = 0.5
DEFAULT_ASPECTS = (0.2, 1.0, 3.0)
DEFAULT_RESOLUTION_DEG = 0.25
N_ICE = 1.31
#: Internal-reflection caps whose throughput is printed (None = the adaptive default).
THROUGHPUT_K = (0, 3, 7, None)
RELOAD_REPEATS = 3
#: R2 lattice constant (Roberts 2018): 1/φ₂ and 1/φ₂² with φ₂ the plastic number.
_R2 = (0.7548776662466927, 0.5698402909980532)


def domain_directions(n):
    """``n`` directions towards the light spread evenly over the fundamental domain, shape (n, 3).

    θ ∈ [0°, 90°] from the c-axis with cos θ uniform (equal solid angle), φ ∈ [0°, 30°].
    """
    k = np.arange(int(n))
    u = (0.5 + k * _R2[0]) % 1.0
    v = (0.5 + k * _R2[1]) % 1.0
    theta = np.arccos(1.0 - u)
    phi = v * math.radians(30.0)
    return direction_from_angles(theta, phi)


def _cpu_seconds(children=False):
    """CPU seconds (user + system) of this process, plus its waited-for children if asked."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN) if children else (resource.RUSAGE_SELF,):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def tracer_throughput(aspect, n_directions, repeats=1, ks=THROUGHPUT_K):
    """Incident directions per second of ``trace_beams`` for each cap K (one process).

    Returns a list of ``{"max_internal", "directions", "seconds", "cpu_seconds", "directions_per_s",
    "beams_per_direction", "max_truncated"}``.
    """
    from ..core.runtime import compute_section

    s = domain_directions(n_directions)
    rows = []
    for k in ks:
        times = []
        for _ in range(max(1, int(repeats))):
            # As the bake traces: one BLAS thread (a second one spins on the small products and
            # doubled the CPU figure, 1.41 CPU-s for 0.82 s wall at aspect 0.2).
            with compute_section():
                t0, c0 = time.perf_counter(), time.process_time()
                res = trace_beams(aspect, N_ICE, s, max_internal=k, prune_tol=TABLE_PRUNE_TOL, keep_paths=False)
                times.append((time.perf_counter() - t0, time.process_time() - c0))
        t, c = sorted(times)[len(times) // 2]
        rows.append({"max_internal": k, "directions": int(n_directions), "seconds": t, "cpu_seconds": c,
                     "directions_per_s": n_directions / t, "beams_per_direction": res.beams.power.size / n_directions,
                     "max_truncated": float(res.truncated.max())})
    return rows


_FRESH_RELOAD = """
import sys, time
from halo_addon.core.table3d import load_table
t0, c0 = time.perf_counter(), time.process_time()
load_table(sys.argv[1])
print(time.perf_counter() - t0, time.process_time() - c0)
"""


def fresh_process_reload(path, repeats=RELOAD_REPEATS):
    """``(wall, cpu)`` seconds of ``load_table`` in new Python processes (imports not counted), median."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
    runs = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", _FRESH_RELOAD, path], env=env, capture_output=True, text=True,
                             check=True).stdout.split()
        runs.append((float(out[-2]), float(out[-1])))
    return sorted(runs)[len(runs) // 2]


def table_figures(aspect, resolution_deg, workers=None, tmpdir=None, compression=None, fresh=True):
    """Bake, save, reload one table; its size, timings (wall and CPU) and bookkeeping figures (dict)."""
    spec = TableSpec(aspect, N_ICE, resolution_deg, None)
    load = os.getloadavg()[0]
    c0 = _cpu_seconds(children=True)
    table = bake_table(spec, workers=workers)
    bake_cpu = _cpu_seconds(children=True) - c0
    summary = table.summary()
    compression = compression or TABLE_COMPRESSION
    with tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
        path = os.path.join(tmp, "table.exr")
        t0 = time.perf_counter()
        save_table(path, table, compression=compression)
        save_s = time.perf_counter() - t0
        disk_bytes = os.path.getsize(path)
        # Write the file out before timing reloads: a cached reload happens long after its
        # bake, not while the kernel is still flushing 160-360 MB of it (measured here: that
        # write-back made reloads 0.2-0.75 s instead of 0.2-0.26 s).
        with open(path, "rb+") as fh:
            os.fsync(fh.fileno())
        reloads = []
        for _ in range(RELOAD_REPEATS):
            t0, c0 = time.perf_counter(), time.process_time()
            back = load_table(path)
            reloads.append((time.perf_counter() - t0, time.process_time() - c0))
            loaded_bytes = back.nbytes  # what a render holds (half-precision fields as stored)
            del back
        fresh_wall, fresh_cpu = fresh_process_reload(path) if fresh else (math.nan, math.nan)
        load_after = os.getloadavg()[0]
    wall, cpu = sorted(reloads)[len(reloads) // 2]
    return {**summary, "bake_target_s": BAKE_TARGET_S, "bake_cpu_seconds": bake_cpu, "bytes_in_memory": loaded_bytes,
            "bytes_on_disk": disk_bytes, "compression": compression, "table_format": TABLE_FORMAT_VERSION,
            "save_seconds": save_s, "reload_seconds": wall, "reload_cpu_seconds": cpu,
            "reload_seconds_all": [r[0] for r in reloads], "reload_cpu_seconds_all": [r[1] for r in reloads],
            "fresh_reload_seconds": fresh_wall, "fresh_reload_cpu_seconds": fresh_cpu,
            "reload_target_s": RELOAD_TARGET_S, "table_prune_tol": TABLE_PRUNE_TOL,
            "load_average_1min_before_bake": load, "load_average_1min_after_reload": load_after}


def _mb(b):
    return f"{b / 1e6:.1f} MB"


def _flags(wall_cpu, target):
    """``"ok/ok"``-style verdicts of (wall, CPU) seconds against a target (shared machine: both)."""
    return "/".join("ok" if t <= target else "MISS" for t in wall_cpu)


def format_report(rows, throughput):
    out = ["3-D incidence tables (n = 1.31, one wavelength, default reflections: until the untraced remainder < "
           f"{rows[0]['remainder_tol'] if rows else 1e-3:g}; beams below TABLE_PRUNE_TOL = {TABLE_PRUNE_TOL:g} pruned; "
           f"stored as table format {TABLE_FORMAT_VERSION}, EXR compression {rows[0]['compression'] if rows else '-'})",
           "n>tol: directions whose untraced remainder is not below it (the adaptive cap binds there)",
           "times: wall/CPU seconds (bake CPU includes its worker processes); reload: median of "
           f"{RELOAD_REPEATS} in this process, and in fresh processes; targets judged on wall/CPU (the slower reload)",
           ""]
    head = (f"{'aspect':>6} {'res':>6} {'dirs':>7} {'beams/dir':>9} {'memory':>9} {'disk':>9} {'bake s':>13} "
            f"{'(≤10)':>9} {'reload s':>11} {'fresh reload':>12} {'(≤0.5)':>9} {'max trunc':>9} {'mean trunc':>10} "
            f"{'n>tol':>6} {'max pruned':>10} {'K max':>5} {'load':>9}")
    out.append(head)
    for r in rows:
        ok_b = _flags((r["bake_seconds"], r["bake_cpu_seconds"]), BAKE_TARGET_S)
        fresh_ok = math.isfinite(r["fresh_reload_seconds"])
        ok_r = _flags((max(r["reload_seconds"], r["fresh_reload_seconds"]) if fresh_ok else r["reload_seconds"],
                       max(r["reload_cpu_seconds"], r["fresh_reload_cpu_seconds"]) if fresh_ok else r["reload_cpu_seconds"]),
                      RELOAD_TARGET_S)
        bake = f"{r['bake_seconds']:.1f}/{r['bake_cpu_seconds']:.1f}"
        reload = f"{r['reload_seconds']:.3f}/{r['reload_cpu_seconds']:.3f}"
        fresh = f"{r['fresh_reload_seconds']:.2f}/{r['fresh_reload_cpu_seconds']:.2f}"
        load = f"{r['load_average_1min_before_bake']:.1f}-{r['load_average_1min_after_reload']:.1f}"
        out.append(f"{r['aspect']:>6g} {r['resolution_deg']:>5g}° {r['directions']:>7d} {r['beams_per_direction']:>9.1f} "
                   f"{_mb(r['bytes_in_memory']):>9} {_mb(r['bytes_on_disk']):>9} {bake:>13} {ok_b:>9} "
                   f"{reload:>11} {fresh:>12} {ok_r:>9} {r['max_truncated']:>9.2e} {r['mean_truncated']:>10.2e} "
                   f"{r['directions_over_remainder_tol']:>6d} {r['max_pruned']:>10.2e} {r['max_internal_traced']:>5d} {load:>9}")
    if throughput:
        out += ["", "beam tracer throughput (one process, directions spread over the fundamental domain)",
                f"{'aspect':>6} {'K':>8} {'dirs':>6} {'seconds':>8} {'CPU s':>7} {'dirs/s':>9} {'beams/dir':>9} {'max trunc':>9}"]
        for aspect, trows in throughput.items():
            for t in trows:
                k = "default" if t["max_internal"] is None else str(t["max_internal"])
                out.append(f"{aspect:>6g} {k:>8} {t['directions']:>6d} {t['seconds']:>8.2f} {t['cpu_seconds']:>7.2f} "
                           f"{t['directions_per_s']:>9.0f} {t['beams_per_direction']:>9.1f} {t['max_truncated']:>9.2e}")
    return "\n".join(out)


def add_parser(subparsers):
    p = subparsers.add_parser("tables", help="table bake/reload time and size, tracer throughput (issue 2 §5)")
    p.add_argument("--aspects", default=",".join(f"{a:g}" for a in DEFAULT_ASPECTS), help="comma-separated aspects")
    p.add_argument("--resolution-deg", type=float, default=DEFAULT_RESOLUTION_DEG, help="table cell (default 0.25°)")
    p.add_argument("--workers", type=int, default=None, help="bake processes (default: the core's rule)")
    p.add_argument("--directions", type=int, default=2000, help="directions for the throughput figures")
    p.add_argument("--compression", choices=COMPRESSIONS, default=TABLE_COMPRESSION,
                   help=f"EXR compression of the saved table (default: the cache's, {TABLE_COMPRESSION})")
    p.add_argument("--no-fresh", action="store_true", help="skip the fresh-process reloads")
    p.add_argument("--no-throughput", action="store_true")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the figures as JSON ('-': stdout)")
    p.set_defaults(func=run)


def run(args):
    aspects = [float(a) for a in args.aspects.split(",") if a.strip()]
    t_start, cpu_start = time.perf_counter(), _cpu_seconds(children=True)
    rows = []
    for a in aspects:
        rows.append(table_figures(a, args.resolution_deg, workers=args.workers, compression=args.compression,
                                  fresh=not args.no_fresh))
        r = rows[-1]
        print(f"baked aspect {a:g} at {args.resolution_deg:g}° in {r['bake_seconds']:.1f} s ({r['bake_cpu_seconds']:.1f} s CPU); "
              f"reload {r['reload_seconds']:.3f} s ({r['reload_cpu_seconds']:.3f} s CPU), fresh process "
              f"{r['fresh_reload_seconds']:.3f} s ({r['fresh_reload_cpu_seconds']:.3f} s CPU)", flush=True)
    throughput = {}
    if not args.no_throughput:
        for a in aspects:
            throughput[a] = tracer_throughput(a, args.directions)
    print(format_report(rows, throughput))
    print(f"\n(benchmark took {time.perf_counter() - t_start:.0f} s wall, {_cpu_seconds(children=True) - cpu_start:.0f} s CPU; "
          f"load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, shared with other jobs)")
    if args.json:
        doc = {"tables": rows, "throughput": {f"{a:g}": t for a, t in throughput.items()},
               "targets": {"bake_s": BAKE_TARGET_S, "reload_s": RELOAD_TARGET_S}}
        text = json.dumps(doc, indent=1, default=float)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w") as f:
                f.write(text)
    return 0
