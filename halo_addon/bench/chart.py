"""The speed–accuracy chart: log–log error against time, one panel per scene (matplotlib)."""

from __future__ import annotations

import math

STYLE = {"table": ("tab:blue", "o"), "montecarlo": ("tab:red", "s"), "paper": ("tab:green", "D")}
#: Series drawn from the table/paper points: (method, legend label, which settings — None: the
#: points that kept their splats' blur in a panel where others took it out, :func:`series_label`
#: —, marker or None for the method's, joined by a line).
_TABLE_SERIES = (
    ("table", "table", lambda st: st.get("integrator") != "cone" and st.get("exit_model") != "linear"
     and st.get("supersample") is None, None, True),
    ("table", "table, cone", lambda st: st.get("integrator") == "cone" and st.get("supersample") is None, "^", True),
    ("table", "table, other map grid", lambda st: st.get("supersample") is not None and st.get("integrator") != "cone",
     "x", False),
    ("table", "table, cone, other map grid", lambda st: st.get("supersample") is not None
     and st.get("integrator") == "cone", "v", False),
    ("table", "table, first-order exits", lambda st: st.get("exit_model") == "linear", "o", False),
    ("table", "table, splats not deblurred", None, "P", False),
    ("paper", "paper", lambda st: True, None, True),
)


#: Label abbreviations on the chart (the JSON and markdown keep the full labels).
_SHORT = (("table ", ""), (" linear exits", " lin."), (" (column)", ""), (" + lattice ", "+"), (", random ", " r"),
          (", equal λ shares", " eqλ"), (" λ", "λ"), ("alpha_band_tol ", "αtol"), ("column_arc_target_deg ", "arc"),
          ("column_kernel_tol ", "ktol"), ("grid ", "D×α "), (" on ", "/"), (", splats not deblurred", " blurred"),
          (" tiers ", " t"))


#: Panels with more table points than this label only the points on their error–time front.
LABEL_ALL_UP_TO = 12


def series_label(point, panel_deblurred):
    """The legend label of the series a table or paper point is drawn in (None: not drawn).
    ``panel_deblurred``: some table point of its panel took its splats' blur out (settings name
    ``splat_deblur`` only when on), so a table point without it kept the blur."""
    kept = panel_deblurred and point["method"] == "table" and not point["setting"].get("splat_deblur")
    for method, label, keep, _, _ in _TABLE_SERIES:
        if point["method"] == method and (kept if keep is None else not kept and keep(point["setting"])):
            return label
    return None


def short_label(label):
    """A point's label as annotated on the chart: ``cone 5λ 1°+2^21 r0.5°`` for ``table cone 5 λ
    (column) 1° + lattice 2^21, random 0.5°``; ``cone 5λ 1° αtol0.01, arc0.8+2^20/0.5° r0.5°``
    for ``table cone 5 λ (column) 1° alpha_band_tol 0.01, column_arc_target_deg 0.8 + lattice
    2^20 on 0.5°, random 0.5°``."""
    for a, b in _SHORT:
        label = label.replace(a, b)
    return label


def write_chart(doc, path, time_key="time_s"):
    """Draw ``doc`` (the speed–accuracy JSON document) into a PNG at ``path``.

    Table points joined in setting order, measured Monte Carlo solid, extrapolated Monte Carlo
    hollow on a dashed line, the paper method a diamond; ``time_key`` ``"time_s"`` (wall time, the
    protocol's figure) or ``"cpu_s"`` (the process's CPU time, robust on a shared machine); the speed–accuracy target as a shaded
    box (error and time both within it), the reference's own error estimates as grey lines (dotted:
    orientation quadrature or coarser table; dash-dot: the table-resolution term when measured).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(doc["scenes"])
    cols = min(4, max(1, len(names)))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, names):
        s = doc["scenes"][name]
        pts = [p for p in s["points"] if time_key in p]
        tables = [p for p in pts if p["method"] != "montecarlo"]
        # A crowded panel (S6: 25 table points within a factor 3 of time) names only the points
        # no other beats in both error and time; the markdown table lists them all.
        named = tables if len(tables) <= LABEL_ALL_UP_TO else [
            p for p in tables if not any(q[time_key] <= p[time_key] and q["error"] <= p["error"]
                                         and (q[time_key], q["error"]) != (p[time_key], p["error"]) for q in tables)]
        # … staggered downwards in order of time, so neighbours on the front do not overprint
        step = 0 if len(named) == len(tables) else 7
        named = {id(p): (3, 3 - step * i) for i, p in enumerate(sorted(named, key=lambda p: p[time_key]))}
        # Settings name the splats' deblur only when on (TableQuality.splat_deblur): in a panel
        # with deblurred points, a table point without it kept the blur (older runs have none).
        deblurred = any(p["setting"].get("splat_deblur") for p in tables)
        for method, label, _, mk, line in _TABLE_SERIES:
            sel = [p for p in pts if p["method"] == method and series_label(p, deblurred) == label]
            if sel:
                c, default_mk = STYLE[method]
                mk = mk or default_mk
                ax.plot([p[time_key] for p in sel], [100 * p["error"] for p in sel], marker=mk, color=c,
                        label=label, lw=1.2 if line else 0.0, ls="-" if line else "none",
                        mfc="none" if not line else c)
                for p in sel:
                    if id(p) in named:
                        ax.annotate(short_label(p["label"]), (p[time_key], 100 * p["error"]), fontsize=6,
                                    xytext=named[id(p)], textcoords="offset points", color=c)
        mc = sorted((p for p in pts if p["method"] == "montecarlo"), key=lambda p: p["setting"]["rays"])
        c, mk = STYLE["montecarlo"]
        if mc:
            ax.plot([p[time_key] for p in mc], [100 * p["error"] for p in mc], marker=mk, color=c,
                    label="montecarlo", lw=1.2)
            ext = [mc[-1]] + [p for p in s.get("mc_extrapolated", []) if time_key in p]
            if len(ext) > 1 and s.get("mc_extrapolation_valid", True):
                ax.plot([p[time_key] for p in ext], [100 * p["error"] for p in ext], ls="--", color=c, lw=1.0)
                ax.plot([p[time_key] for p in ext[1:]], [100 * p["error"] for p in ext[1:]], ls="none", marker=mk,
                        mfc="none", color=c, label="MC extrapolated N^-½")
        t = s.get("targets", {}).get("speed_accuracy")
        if t:
            ax.fill_between([1e-3, t[1]], 1e-3, 100 * t[0], color="tab:green", alpha=0.12, lw=0,
                            label=f"target ≤{100 * t[0]:g}% ≤{t[1]:g} s")
        ref = s.get("reference", {})
        if ref.get("error_estimate"):
            ax.axhline(100 * ref["error_estimate"], color="grey", ls=":", lw=1.0, label="reference's own error")
        if ref.get("resolution_check"):
            ax.axhline(100 * ref["resolution_check"]["error"], color="grey", ls="-.", lw=1.0,
                       label="reference's resolution term")
        ax.set_xscale("log")
        ax.set_yscale("log")
        title = f"{name}: {s['description']}"
        if not s.get("mc_extrapolation_valid", True):
            title += f"\nMC error ∝ N^{s['mc_slope']:.2f}: biased vs reference, extrapolation invalid"
        ax.set_title(title, fontsize=7)
        ax.set_xlabel("wall time, s (median)" if time_key == "time_s" else "process CPU time, s (median)", fontsize=7)
        ax.set_ylabel(f"relative L1, % ({s['metric']} metric)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.grid(True, which="both", alpha=0.25)
        shown = pts + [p for p in s.get("mc_extrapolated", []) if time_key in p]
        all_t = [p[time_key] for p in shown]
        all_e = [100 * p["error"] for p in shown]
        if ref.get("error_estimate"):
            all_e.append(100 * ref["error_estimate"])
        if ref.get("resolution_check"):
            all_e.append(100 * ref["resolution_check"]["error"])
        if t:
            all_t.append(t[1])
            all_e.append(100 * t[0])
        ax.set_xlim(min(all_t) / 2, max(all_t) * 2)
        ax.set_ylim(min(all_e) / 2, max(all_e) * 2)
        ax.legend(fontsize=5, loc="upper right")
    m = doc["machine"]
    fig.suptitle(f"halo_addon speed vs accuracy ({'quick CI' if doc.get('quick') else 'full'} run, one machine)\n"
                 f"{m['cores']} cores, {m['cpu']}, {doc['started_utc']}", fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.1 / rows))
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
