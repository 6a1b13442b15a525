"""Operators: bake, remove, edit the population list, apply presets.

:func:`bake_world` is the whole bake as a plain function (the operator, the auto re-bake
handler and scripts call it): find the sun, gather, validate — and only then touch the file.
"""

import dataclasses
import math
import threading
import time
from types import SimpleNamespace

import bpy
from bpy.props import EnumProperty

from . import nodes
from .gather import GatherError, auto_bake_scene, auto_plan, auto_view, describe_plan, gather_scene, quality_settings
from .sun import SunError, find_sun, scene_sun_lamp

#: The untouched defaults: random columns, aspect 1 (22° and 46° halos; DESIGN §4 scene S1).
DEFAULT_POPULATION = {"aspect": 1.0, "orientation": "random", "tilt_sigma": math.radians(1.0), "weight": 1.0}


def _axis(dist="uniform", mean_deg=0.0, sigma_deg=0.0):
    return {"dist": dist, "mean": math.radians(mean_deg), "sigma": math.radians(sigma_deg)}


def _pop(aspect, orientation, weight=1.0, tilt_sigma_deg=1.0, axes=None):
    values = {"aspect": aspect, "orientation": orientation, "tilt_sigma": math.radians(tilt_sigma_deg), "weight": weight}
    if axes is not None:
        values["axes"] = axes
    return values


#: Presets: (identifier, label, description, populations).
PRESETS = (
    ("HALO_22", "22° Halo", "Long random columns: a strong 22° halo, a faint 46°", (_pop(3.0, "random"),)),
    ("HALO_22_46", "22° + 46° Halos", "Random columns of aspect 1 (the defaults)", (_pop(1.0, "random"),)),
    ("SUNDOGS_CZA", "Sundogs and Circumzenithal Arc", "Plates of aspect 0.2, tilt σ 1°", (_pop(0.2, "plate"),)),
    ("TANGENT_ARCS", "Tangent Arcs", "Singly oriented columns of aspect 2, tilt σ 1°, over a weak 22° halo", (_pop(2.0, "column", 0.7), _pop(1.0, "random", 0.3))),
    ("PARRY", "Parry Arcs", "Parry columns of aspect 2, σ 0.5°, with singly oriented columns", (_pop(2.0, "parry", 0.5, 0.5), _pop(2.0, "column", 0.5))),
    (
        "DISPLAY",
        "Full Display",
        "Random columns, plates and oriented columns (DESIGN §4 scene S6)",
        (_pop(1.0, "random", 0.5), _pop(0.2, "plate", 0.3), _pop(2.0, "column", 0.2)),
    ),
    (
        "PAPER",
        "Paper (Furuta 2011)",
        "The paper's case: rays perpendicular to the c-axis, rotation about the c-axis uniform",
        (_pop(2.0, "axes", axes=(_axis("uniform"), _axis("normal"), _axis("normal"))),),
    ),
)


def apply_population_values(pop, values):
    """Set a ``HALO_PG_population`` from a preset/default dict."""
    pop.enabled = True
    for key in ("aspect", "orientation", "tilt_sigma", "weight"):
        setattr(pop, key, values[key])
    for law, axis_values in zip((pop.axis_x, pop.axis_y, pop.axis_z), values.get("axes", (_axis(),) * 3)):
        for key, value in axis_values.items():
            setattr(law, key, value)


def _default_populations():
    return [SimpleNamespace(enabled=True, axis_x=None, axis_y=None, axis_z=None, **DEFAULT_POPULATION)]


def ensure_initialised(settings):
    """Give never-touched settings the default population (an emptied list stays empty)."""
    if not settings.initialised:
        settings.initialised = True
        if len(settings.populations) == 0:
            apply_population_values(settings.populations.add(), DEFAULT_POPULATION)
            settings.populations[-1].name = "Random columns"


def compute_halo(core_scene, quality):
    """Bake with the ``table`` method, falling back to ``montecarlo`` if it is not available.

    ``quality`` is a key of ``QUALITY_SETTINGS`` or a settings dict (:func:`.gather.quality_settings`).
    Returns ``(RenderResult, note)``; ``note`` says which method ran and why.
    """
    from ..core.render import render_scene

    q = quality if isinstance(quality, dict) else quality_settings(quality)
    try:
        def render(table_quality):
            return render_scene(core_scene, method="table", width=q["width"], height=q["height"], quality=table_quality,
                                threads=q.get("threads"))

        tq = q["table_quality"]
        if q.get("auto") is not None and _lattice_runs(core_scene, tq):
            # Auto: a trial with fewer orientations, kept if its measured noise is within budget.
            from ..core.auto import render_verified
            from ..core.conventions import sun_direction

            sun_dir = sun_direction(core_scene.sun.elevation_rad, core_scene.sun.azimuth_rad)
            result, check = render_verified(render, q["auto"], q.get("camera"), sun_dir, quality=tq)
            result.info["auto_check"] = check
            return result, ""
        return render(tq), ""
    except (NotImplementedError, ImportError) as exc:
        note = f"table method unavailable ({exc}); used montecarlo with {q['rays']:,} rays per wavelength"
    return render_scene(core_scene, method="montecarlo", width=q["width"], height=q["height"], rays=q["rays"], seed=0), note


def _lattice_runs(core_scene, table_quality):
    """Whether any oriented population of ``core_scene`` is sampled by the orientation lattice
    (the cone integrator, where it covers the law, has no orientation noise to verify)."""
    from ..core.render_table import uses_cone

    if isinstance(table_quality, str) or table_quality.integrator != "cone":
        return True
    return any(p.orientation.kind != "random" and not uses_cone(p, table_quality) for p in core_scene.populations)


def bake_problem(scene):
    """Why Bake cannot run for ``scene`` (a sentence), or None. Changes nothing."""
    world = scene.world
    try:
        if world is None:
            if scene_sun_lamp(scene) is None:
                raise SunError("No Sun lamp: add one to the scene (the halo's default sun is the scene's Sun lamp)")
        else:
            settings = world.halo
            sun = find_sun(world, scene)
            gather_scene(settings, sun, None if settings.initialised else _default_populations())
            if settings.quality == "AUTO":
                auto_plan(settings, scene, sun)
    except (SunError, GatherError) as exc:
        return str(exc)
    return None


class BakeError(ValueError):
    """The scene cannot be baked; the message says what to fix."""


def animation_elevations(scene, world, step_rad):
    """Elevations (radians, ascending, spacing ``step_rad``) covering every frame's sun.

    Visits each frame of the scene's range (the current frame is restored).
    """
    current = scene.frame_current
    visited = []
    try:
        for frame in range(scene.frame_start, scene.frame_end + 1):
            scene.frame_set(frame)
            visited.append(find_sun(world, scene).elevation_rad)
    finally:
        scene.frame_set(current)
    low, high = min(visited), max(visited)
    count = max(1, int(math.ceil((high - low) / step_rad - 1e-9)) + 1)
    return [low + k * step_rad for k in range(count)]


def prepare_bake(scene):
    """Validate, then create what a bake needs: ``(world, sun, core_scenes, quality, auto)``.

    ``core_scenes`` holds one scene per baked elevation (one, unless ``bake_animation``);
    ``quality`` the bake settings dict (:func:`.gather.quality_settings`); ``auto`` the
    ``AutoPlan`` of the Auto quality (its map size, table, orientations, wavelengths), else None.

    Raises :class:`BakeError` before anything in the file changes (not even a missing World
    is created); afterwards the World exists and has its default population if untouched.
    """
    problem = bake_problem(scene)
    if problem:
        raise BakeError(problem)
    world = nodes.ensure_world(scene)
    ensure_initialised(world.halo)
    settings = world.halo
    try:
        sun = find_sun(world, scene)
        elevations = [sun.elevation_rad]
        if settings.bake_animation and sun.source != "MANUAL":
            elevations = animation_elevations(scene, world, settings.elevation_step)
        auto = None
        if settings.quality == "AUTO":
            # The camera's view is probed: path classes and wavelengths it would not show
            # within the tolerance are dropped, the lattice sized by the noise it would see.
            core_scene, auto = auto_bake_scene(settings, scene, sun, gather_scene(settings, sun), elevations)
            quality = quality_settings(settings.quality, auto, auto_view(scene, sun, elevations), settings.integrator)
        else:
            core_scene = gather_scene(settings, sun)
            quality = quality_settings(settings.quality, auto, integrator=settings.integrator)
    except (SunError, GatherError) as exc:
        raise BakeError(str(exc)) from None
    quality = dict(quality, threads=bake_threads(scene))
    return world, sun, [dataclasses.replace(core_scene, sun=dataclasses.replace(core_scene.sun, elevation_rad=h)) for h in elevations], quality, auto


def bake_threads(scene):
    """Worker threads for a bake: Blender's render threads (Render ▸ Performance ▸ Threads,
    ``scene.render.threads``), unless ``HALO_ADDON_THREADS`` is set (then None: the core reads it)."""
    import os

    from ..core.runtime import THREADS_ENV

    if os.environ.get(THREADS_ENV, "").strip():
        return None
    threads = int(getattr(scene.render, "threads", 0) or 0)
    return threads if threads >= 1 else None


def compute_halos(core_scenes, quality):
    """Bake each scene (:func:`compute_halo`); returns ``(results, note)``."""
    results, notes = [], []
    for core_scene in core_scenes:
        result, note = compute_halo(core_scene, quality)
        results.append(result)
        if note and note not in notes:
            notes.append(note)
    return results, "; ".join(notes)


def _describe_checks(results):
    """``", trial 2×2^k kept (noise 0.6%)"``-like text for the Auto bake's verified trials."""
    checks = [r.info.get("auto_check") for r in results]
    checks = [c for c in checks if c and c.get("trial_orientations")]
    if not checks:
        return ""
    k = int(round(math.log2(checks[0]["trial_orientations"])))
    kept = sum(1 for c in checks if c["accepted"])
    worst = max(c["measured_noise"] for c in checks if c["measured_noise"] is not None)
    if kept == len(checks):
        return f", trial 2×2^{k} kept (measured noise {100.0 * worst:.1f}%)"
    if kept == 0:
        return f", trial 2×2^{k} too noisy ({100.0 * worst:.1f}%): the planned count baked"
    return f", trial 2×2^{k} kept for {kept} of {len(checks)} elevations (measured noise up to {100.0 * worst:.1f}%)"


def finish_bake(world, sun, results, note, seconds, auto=None):
    """Store computed halos in the file (image, nodes, bookkeeping); returns the report text.

    ``auto`` (the Auto quality's ``AutoPlan``) is summarised at the front of ``bake_info``.

    Several results (ascending, evenly spaced elevations) are stacked into one image: map k
    fills rows ``[k·H, (k+1)·H)`` counted from the bottom, as Blender stores pixels.
    """
    import numpy as np

    from ..core.render import exr_header

    settings = world.halo
    result = results[0]
    elevations = [r.scene.sun.elevation_rad for r in results]
    step_rad = elevations[1] - elevations[0] if len(results) > 1 else 0.0
    rgb = np.concatenate([r.rgb for r in reversed(results)], axis=0)  # top-down rows: last map on top
    metadata = exr_header(result)
    metadata["halo.elevations_deg"] = ", ".join(f"{math.degrees(h):.4f}" for h in elevations)
    nodes.install(world, rgb, metadata, sun, stack=(elevations[0], step_rad, len(results)))
    settings.baked_elevation = elevations[0]
    settings.baked_elevation_step = step_rad
    settings.baked_elevation_count = len(results)
    settings.bake_method = result.method
    height, width = result.rgb.shape[:2]
    span = f", {len(results)} elevations {math.degrees(elevations[0]):.1f}°–{math.degrees(elevations[-1]):.1f}°" if len(results) > 1 else ""
    method = result.method + (", cone" if "cone" in result.info.get("integrators", ()) else "")
    settings.bake_info = f"{method}, {width}×{height}{span}, {seconds:.1f} s, forward beam {result.forward_fraction:.3f}"
    if auto is not None:
        settings.bake_info = f"{describe_plan(auto, settings.spectral)}{_describe_checks(results)}; {settings.bake_info}"
    message = f"Halo baked ({settings.bake_info})" + (f"; {note}" if note else "")
    for warning in result.info.get("warnings", []):
        message += f"; warning: {warning}"
    return message


class _BakeInProgress:
    """Re-entry guard: an animation bake steps through frames, which fires frame handlers."""

    active = False


BAKE_IN_PROGRESS = _BakeInProgress()


def bake_world(scene, wm=None):
    """Bake the halo of ``scene``'s World synchronously; returns ``(ok, message)``."""
    if BAKE_IN_PROGRESS.active:
        return False, "A halo bake is already running"
    BAKE_IN_PROGRESS.active = True
    try:
        return _bake_world(scene, wm)
    finally:
        BAKE_IN_PROGRESS.active = False


def _bake_world(scene, wm):
    try:
        world, sun, core_scenes, quality, auto = prepare_bake(scene)
    except BakeError as exc:
        return False, str(exc)
    started = time.perf_counter()
    if wm is not None:
        wm.progress_begin(0, 1)
    try:
        result, note = compute_halos(core_scenes, quality)
    finally:
        if wm is not None:
            wm.progress_end()
    return True, finish_bake(world, sun, result, note, time.perf_counter() - started, auto)


class BakeJob:
    """A bake whose computation runs in a worker thread, for the interactive (modal) button.

    Only the pure-numpy core runs in the thread (it never touches ``bpy``); gathering before and
    storing after happen on Blender's main thread. Cancelling drops the result: the worker
    finishes in the background and nothing in the file changes.
    """

    def __init__(self, scene):
        self.world, self.sun, self.core_scenes, self.quality, self.auto = prepare_bake(scene)
        self.result = self.note = self.error = None
        self.started = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="halo-bake", daemon=True)

    def _run(self):
        try:
            self.result, self.note = compute_halos(self.core_scenes, self.quality)
        except Exception as exc:  # handed to the main thread by finish()
            self.error = exc

    def start(self):
        self._thread.start()
        return self

    @property
    def done(self):
        return not self._thread.is_alive()

    def finish(self):
        """Wait for the worker and store its halo; returns the report text (re-raises its error)."""
        self._thread.join()
        if self.error is not None:
            raise self.error
        return finish_bake(self.world, self.sun, self.result, self.note, time.perf_counter() - self.started, self.auto)


class HALO_OT_bake(bpy.types.Operator):
    """Bake the halo of the World's crystal populations for the current sun elevation"""

    bl_idname = "halo.bake"
    bl_label = "Bake Halo"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        # Headless scripts get the problem from execute() (an ERROR report in the log) instead
        # of a poll failure, so `bpy.ops.halo.bake()` in a batch job always says what is wrong.
        if bpy.app.background:
            return True
        problem = bake_problem(context.scene)
        if problem:
            cls.poll_message_set(problem)
            return False
        return True

    def execute(self, context):
        ok, message = bake_world(context.scene, context.window_manager)
        if not ok:
            self.report({"ERROR"}, message)
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def invoke(self, context, event):
        """The button: bake in a worker thread, progress on the cursor and status bar, Esc cancels."""
        if context.window is None:
            return self.execute(context)
        try:
            self._job = BakeJob(context.scene).start()
        except BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm = context.window_manager
        self._ticks = 0
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        context.workspace.status_text_set("Baking halo… Esc to cancel")
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._end(context)
            self.report({"WARNING"}, "Halo bake cancelled; nothing changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._ticks += 1
        context.window_manager.progress_update(self._ticks % 100)
        if not self._job.done:
            return {"RUNNING_MODAL"}
        self._end(context)
        try:
            message = self._job.finish()
        except Exception as exc:
            self.report({"ERROR"}, f"Halo bake failed: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)


class HALO_OT_remove(bpy.types.Operator):
    """Remove the baked halo (nodes, node group, image) and restore the World's own shader"""

    bl_idname = "halo.remove"
    bl_label = "Remove Halo"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        world = context.scene.world
        if world is None or not nodes.remove_halo(world):
            self.report({"WARNING"}, "No baked halo to remove")
            return {"CANCELLED"}
        world.halo.bake_method = ""
        world.halo.bake_info = ""
        self.report({"INFO"}, "Halo removed")
        return {"FINISHED"}


def _settings(context):
    world = getattr(context, "world", None) or context.scene.world
    return None if world is None else world.halo


class HALO_OT_population_add(bpy.types.Operator):
    """Add a crystal population (random columns)"""

    bl_idname = "halo.population_add"
    bl_label = "Add Population"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _settings(context) is not None

    def execute(self, context):
        settings = _settings(context)
        ensure_initialised(settings)
        pop = settings.populations.add()
        apply_population_values(pop, DEFAULT_POPULATION)
        pop.name = f"Population {len(settings.populations)}"
        settings.active_population_index = len(settings.populations) - 1
        return {"FINISHED"}


class HALO_OT_population_remove(bpy.types.Operator):
    """Remove the active crystal population"""

    bl_idname = "halo.population_remove"
    bl_label = "Remove Population"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        settings = _settings(context)
        return settings is not None and len(settings.populations) > 0

    def execute(self, context):
        settings = _settings(context)
        settings.initialised = True
        settings.populations.remove(settings.active_population_index)
        settings.active_population_index = max(0, min(settings.active_population_index, len(settings.populations) - 1))
        return {"FINISHED"}


class HALO_OT_population_move(bpy.types.Operator):
    """Move the active crystal population up or down the list"""

    bl_idname = "halo.population_move"
    bl_label = "Move Population"
    bl_options = {"REGISTER", "UNDO"}

    direction: EnumProperty(items=(("UP", "Up", ""), ("DOWN", "Down", "")))

    @classmethod
    def poll(cls, context):
        settings = _settings(context)
        return settings is not None and len(settings.populations) > 1

    def execute(self, context):
        settings = _settings(context)
        i = settings.active_population_index
        j = i - 1 if self.direction == "UP" else i + 1
        if not 0 <= j < len(settings.populations):
            return {"CANCELLED"}
        settings.populations.move(i, j)
        settings.active_population_index = j
        return {"FINISHED"}


class HALO_OT_preset(bpy.types.Operator):
    """Replace the crystal populations by a preset"""

    bl_idname = "halo.preset"
    bl_label = "Halo Preset"
    bl_options = {"REGISTER", "UNDO"}

    preset: EnumProperty(name="Preset", items=[(key, label, description) for key, label, description, _ in PRESETS])

    @classmethod
    def poll(cls, context):
        return _settings(context) is not None

    def execute(self, context):
        settings = _settings(context)
        settings.initialised = True
        settings.populations.clear()
        key, label, _, populations = next(p for p in PRESETS if p[0] == self.preset)
        for k, values in enumerate(populations):
            pop = settings.populations.add()
            apply_population_values(pop, values)
            pop.name = f"{label} {k + 1}" if len(populations) > 1 else label
        settings.active_population_index = 0
        return {"FINISHED"}


classes = (HALO_OT_bake, HALO_OT_remove, HALO_OT_population_add, HALO_OT_population_remove, HALO_OT_population_move, HALO_OT_preset)
