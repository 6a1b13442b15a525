"""Blender integration without renders: registration, settings, panels, bake bookkeeping, the
World node tree (kept, re-used, removed), and clear errors for bad settings.
"""

import math

import pytest

import blender_helpers as bh
from blender_helpers import blender_clean_exit, bpy  # noqa: F401 (the fixture is autouse)

import halo_addon
from halo_addon.blender import gather, nodes, ops, panels, props
from halo_addon.blender.sun import find_sun
from halo_addon.core.scene import ORIENTATION_KINDS, Scene


def _tree_signature(world):
    """Everything that identifies a World's node set-up: nodes, links, group nodes, drivers."""
    def of(tree):
        node_set = sorted((n.name, n.bl_idname, n.parent.name if n.parent else "") for n in tree.nodes)
        links = sorted((l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier) for l in tree.links)
        return node_set, links

    group = bpy.data.node_groups[nodes.group_name(world)]
    drivers = sorted((d.data_path, d.array_index, d.driver.expression, tuple((v.name, v.targets[0].data_path) for v in d.driver.variables)) for d in group.animation_data.drivers)
    return of(world.node_tree), of(group), drivers, sorted(bpy.data.images.keys()), sorted(bpy.data.node_groups.keys())


def test_register_and_unregister_twice():
    halo_addon.unregister()
    assert not hasattr(bpy.types.World, "halo")
    halo_addon.register()
    halo_addon.unregister()
    assert not hasattr(bpy.types, "HALO_OT_bake")
    halo_addon.register()
    assert hasattr(bpy.types.World, "halo") and hasattr(bpy.ops.halo, "bake")


def test_properties_survive_save_and_reload(tmp_path):
    scene = bh.fresh_file()
    world = bpy.data.worlds.new("Sky")
    scene.world = world
    s = world.halo
    pop = s.populations.add()
    pop.name, pop.aspect, pop.orientation, pop.tilt_sigma, pop.weight = "Plates", 0.2, "plate", math.radians(2.5), 0.3
    pop.axis_y.dist, pop.axis_y.sigma = "normal", 0.5
    s.sun_source, s.sun_elevation, s.strength, s.spectral, s.wavelength_count, s.quality, s.camera_only = "MANUAL", math.radians(33.0), 0.25, True, 12, "FINAL", False
    s.integrator = "CONE"
    path = str(tmp_path / "settings.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bh.fresh_file()
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    s = bpy.data.worlds["Sky"].halo
    pop = s.populations[0]
    assert (pop.name, pop.orientation, pop.axis_y.dist) == ("Plates", "plate", "normal")
    assert pop.aspect == pytest.approx(0.2) and pop.tilt_sigma == pytest.approx(math.radians(2.5)) and pop.weight == pytest.approx(0.3)
    assert (s.sun_source, s.spectral, s.wavelength_count, s.quality, s.camera_only, s.integrator) == ("MANUAL", True, 12, "FINAL", False, "CONE")
    assert s.sun_elevation == pytest.approx(math.radians(33.0)) and s.strength == pytest.approx(0.25)


def test_bake_on_a_scene_with_only_a_sun_lamp_creates_world_group_and_packed_float_image():
    scene = bh.fresh_file()
    assert scene.world is None
    bh.add_sun_lamp(scene, 25.0)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    world = scene.world
    assert world is not None and world.use_nodes
    group_node = world.node_tree.nodes[nodes.GROUP_NODE]
    assert group_node.node_tree.name == nodes.group_name(world) and group_node.parent.name == nodes.FRAME_NODE
    output = nodes.active_world_output(world.node_tree)
    assert output.inputs["Surface"].links[0].from_node == group_node
    image = bpy.data.images[nodes.image_name(world)]
    assert image.packed_file is not None and image.is_float and image.file_format == "OPEN_EXR"
    assert image["halo.units"] == "1/sr" and image["halo.method"] == world.halo.bake_method
    assert world.halo.baked_elevation == pytest.approx(math.radians(25.0), abs=1e-6)
    # Defaults untouched: one population of random columns, aspect 1 (22° + 46°).
    assert [(p.orientation, p.aspect) for p in world.halo.populations] == [("random", 1.0)]


def test_bake_twice_gives_the_same_tree():
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    bpy.ops.halo.bake()
    first = _tree_signature(scene.world)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    assert _tree_signature(scene.world) == first


def test_the_users_sky_texture_chain_survives_bake_and_remove():
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    tree = world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    sky.name = "Sky Texture"
    background = tree.nodes["Background"]
    tree.links.new(sky.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = 0.3
    user_nodes = sorted((n.name, n.bl_idname) for n in tree.nodes)
    user_links = sorted((l.from_node.name, l.to_node.name, l.to_socket.identifier) for l in tree.links)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    group_node = tree.nodes[nodes.GROUP_NODE]
    assert group_node.inputs["Shader"].links[0].from_node == background
    assert sky.outputs["Color"].links[0].to_node == background and background.inputs["Strength"].default_value == pytest.approx(0.3)
    assert set(user_nodes) <= {(n.name, n.bl_idname) for n in tree.nodes}
    assert bpy.ops.halo.remove() == {"FINISHED"}
    assert sorted((n.name, n.bl_idname) for n in tree.nodes) == user_nodes
    assert sorted((l.from_node.name, l.to_node.name, l.to_socket.identifier) for l in tree.links) == user_links
    assert nodes.group_name(world) not in bpy.data.node_groups and nodes.image_name(world) not in bpy.data.images


def test_sun_elevation_change_marks_the_bake_stale_and_azimuth_does_not():
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 20.0)
    bpy.ops.halo.bake()
    halo = scene.world.halo
    assert not halo.is_stale
    bh.set_sun_angles(lamp, 20.0, 70.0)
    assert not halo.is_stale
    bh.set_sun_angles(lamp, 24.0, 70.0)
    assert halo.is_stale
    bpy.ops.halo.bake()
    assert not halo.is_stale


def _file_state():
    return (
        sorted(bpy.data.worlds.keys()),
        sorted(bpy.data.images.keys()),
        sorted(bpy.data.node_groups.keys()),
        [(w.name, sorted(n.name for n in w.node_tree.nodes) if w.node_tree else None) for w in bpy.data.worlds],
    )


def _no_sun(scene):
    pass


def _no_sun_with_world(scene):
    nodes.ensure_world(scene)


def _zero_populations(scene):
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    world.halo.initialised = True


def _zero_weights(scene):
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    ops.ensure_initialised(world.halo)
    world.halo.populations[0].weight = 0.0


def _sky_source_without_sky(scene):
    bh.add_sun_lamp(scene, 20.0)
    nodes.ensure_world(scene).halo.sun_source = "SKY"


@pytest.mark.parametrize(
    "make_bad, words",
    [
        (_no_sun, "Sun lamp"),
        (_no_sun_with_world, "Sun lamp"),
        (_zero_populations, "No crystal populations"),
        (_zero_weights, "sum to 0"),
        (_sky_source_without_sky, "Sky Texture"),
    ],
)
def test_bad_settings_report_a_clear_error_and_change_nothing(make_bad, words):
    scene = bh.fresh_file()
    make_bad(scene)
    before = _file_state()
    problem = ops.bake_problem(scene)
    assert problem is not None and words in problem
    with pytest.raises(RuntimeError, match=words):  # bpy turns an ERROR report into RuntimeError
        bpy.ops.halo.bake()
    assert _file_state() == before


@pytest.mark.parametrize("preset", [p[0] for p in ops.PRESETS])
def test_every_preset_gathers_into_a_valid_core_scene(preset):
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 22.0)
    world = nodes.ensure_world(scene)
    with bpy.context.temp_override(world=world):
        assert bpy.ops.halo.preset(preset=preset) == {"FINISHED"}
    core = gather.gather_scene(world.halo, find_sun(world, scene))
    assert isinstance(core, Scene) and core.sun.azimuth_rad == 0.0
    assert core.sun.elevation_rad == pytest.approx(math.radians(22.0), abs=1e-6)
    assert sum(p.weight for p in core.populations) == pytest.approx(1.0)
    assert all(p.orientation.kind in ORIENTATION_KINDS for p in core.populations)


def test_population_list_operators():
    scene = bh.fresh_file()
    world = nodes.ensure_world(scene)
    with bpy.context.temp_override(world=world):
        bpy.ops.halo.population_add()  # untouched settings get the default population first
        bpy.ops.halo.population_add()
        assert len(world.halo.populations) == 3 and world.halo.active_population_index == 2
        world.halo.populations[2].aspect = 3.0
        bpy.ops.halo.population_move(direction="UP")
        assert world.halo.populations[1].aspect == 3.0 and world.halo.active_population_index == 1
        for _ in range(3):
            bpy.ops.halo.population_remove()
    assert len(world.halo.populations) == 0 and ops.bake_problem(scene) is not None


class _StubLayout:
    """A stand-in for ``UILayout`` that checks every property and operator a panel names."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = self.enabled = self.active = False
        self.scale_y = 1.0

    def _child(self, *args, **kwargs):
        return _StubLayout(self.log)

    row = column = box = split = _child

    def separator(self, *args, **kwargs):
        pass

    def label(self, *args, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{data.bl_rna.identifier} has no property {name!r}"
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        module, _, op = idname.partition(".")
        assert hasattr(getattr(bpy.ops, module), op) and getattr(getattr(bpy.ops, module), op).get_rna_type(), idname
        self.log.append(("operator", idname))
        return type("OperatorProperties", (), {})()

    def operator_menu_enum(self, idname, prop, **kwargs):
        module, _, op = idname.partition(".")
        assert prop in getattr(getattr(bpy.ops, module), op).get_rna_type().properties, (idname, prop)
        self.log.append(("operator", idname))

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kwargs):
        assert hasattr(bpy.types, list_type), list_type
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("list", prop))


def test_every_panel_draws_with_a_stub_layout_naming_only_existing_properties_and_operators():
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    with bpy.context.temp_override(world=world):
        bpy.ops.halo.preset(preset="PAPER")
    log = []
    settings = world.halo
    for source in ("LAMP", "MANUAL", "SKY"):
        settings.sun_source = source
        for kind in ("random", "plate", "axes"):
            settings.populations[0].orientation = kind
            settings.populations[0].axis_y.dist = "normal"
            for panel_cls in panels.classes[1:]:
                with bpy.context.temp_override(world=world):
                    assert panel_cls.poll(bpy.context)
                    _draw(panel_cls, bpy.context, _StubLayout(log))
    named = {name for kind, name in log if kind in ("prop", "operator", "list")}
    assert {"halo.bake", "halo.remove", "halo.preset", "halo.population_add", "strength", "camera_only", "sun_source", "sun_object", "sun_elevation", "aspect", "tilt_sigma", "dist", "sigma", "quality", "spectral", "populations"} <= named
    with bpy.context.temp_override(world=None):
        assert not panels.HALO_PT_world_halo.poll(bpy.context)


def _draw(panel_cls, context, layout):
    """Run ``panel_cls.draw`` with ``self.layout`` = the stub (draw() never runs headless)."""
    stand_in = type("PanelStandIn", (), {"layout": layout})()
    panel_cls.draw(stand_in, context)


def test_ui_list_draws_its_items_with_a_stub_layout():
    scene = bh.fresh_file()
    world = nodes.ensure_world(scene)
    ops.ensure_initialised(world.halo)
    log = []
    item = world.halo.populations[0]
    panels.HALO_UL_populations.draw_item(None, bpy.context, _StubLayout(log), world.halo, item, 0, world.halo, "active_population_index", 0)
    assert {"enabled", "name", "orientation", "weight"} <= {name for kind, name in log if kind == "prop"}


def test_bake_job_computes_in_a_worker_thread_and_stores_on_finish():
    """The interactive button's job: nothing stored until finish(); then the same as a bake."""
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    job = ops.BakeJob(scene)
    assert nodes.image_name(scene.world) not in bpy.data.images
    job.start()
    message = job.finish()
    assert job.done and "Halo baked" in message
    assert scene.world.halo.bake_method and nodes.image_name(scene.world) in bpy.data.images
    first = _tree_signature(scene.world)
    assert bpy.ops.halo.bake() == {"FINISHED"} and _tree_signature(scene.world) == first


def test_bake_job_refuses_bad_settings_before_touching_the_file():
    scene = bh.fresh_file()
    with pytest.raises(ops.BakeError, match="Sun lamp"):
        ops.BakeJob(scene)
    assert scene.world is None and not bpy.data.worlds


@pytest.mark.parametrize("animated", [False, True])
def test_every_driver_is_a_simple_expression_that_runs_without_trusted_scripts(animated):
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 20.0, 30.0)
    if animated:
        scene.frame_start, scene.frame_end = 1, 2
        lamp.keyframe_insert("rotation_euler", frame=1)
        bh.set_sun_angles(lamp, 22.0, 30.0)
        lamp.keyframe_insert("rotation_euler", frame=2)
        nodes.ensure_world(scene).halo.bake_animation = True
    assert bpy.ops.halo.bake() == {"FINISHED"}
    drivers = bpy.data.node_groups[nodes.group_name(scene.world)].animation_data.drivers
    assert len(drivers) >= 5 + (1 if animated else 0)
    for fcurve in drivers:
        driver = fcurve.driver
        assert driver.is_valid and driver.is_simple_expression, (fcurve.data_path, driver.expression)
        assert all(v.type == "SINGLE_PROP" for v in driver.variables)


def test_a_flat_colour_world_keeps_its_colour_under_the_halo():
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    world = bpy.data.worlds.new("Flat")
    world.use_nodes = False
    world.color = (0.2, 0.3, 0.4)
    scene.world = world
    assert bpy.ops.halo.bake() == {"FINISHED"}
    group_node = world.node_tree.nodes[nodes.GROUP_NODE]
    background = group_node.inputs["Shader"].links[0].from_node
    assert background.bl_idname == "ShaderNodeBackground"
    assert tuple(background.inputs["Color"].default_value)[:3] == pytest.approx((0.2, 0.3, 0.4))


#: Preview bakes of S2-like plates (2° table) by both integrators share the table, so its cell
#: error cancels: they differ by the lattice's 2^16-orientation noise and the cone's polar grid,
#: 0.7 % at the coarse metric (measured 2026-12-22). 3 %: room for other seeds and platforms, yet
#: a mis-normalised cone map (an error of the whole map) or missing sundogs read far above it.
CONE_LATTICE_PREVIEW_TOL = 0.03


def test_the_cone_integrator_bakes_plates_like_the_lattice_and_says_so_in_the_info():
    import numpy as np

    from halo_addon.core.conventions import sun_direction
    from halo_addon.core.metrics import relative_l1

    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    ops.ensure_initialised(world.halo)
    pop = world.halo.populations[0]
    pop.orientation, pop.aspect, pop.tilt_sigma = "plate", 0.2, math.radians(1.0)
    maps = {}
    for integrator in ("LATTICE", "CONE"):
        world.halo.integrator = integrator
        assert bpy.ops.halo.bake() == {"FINISHED"}
        assert ("cone" in world.halo.bake_info) == (integrator == "CONE")
        image = bpy.data.images[nodes.image_name(world)]
        w, h = image.size
        maps[integrator] = np.array(image.pixels[:], dtype=np.float64).reshape(h, w, 4)[::-1, :, 0]
    assert np.all(np.isfinite(maps["CONE"])) and maps["CONE"].max() > 0.0
    err = relative_l1(maps["CONE"], maps["LATTICE"], sun_direction(math.radians(20.0), 0.0), metric="coarse")
    print(f"cone vs lattice, Preview plates: coarse L1 {err:.4f}")
    assert err <= CONE_LATTICE_PREVIEW_TOL


def test_the_bake_takes_blenders_render_threads_unless_the_environment_caps_them(monkeypatch):
    """Render ▸ Performance ▸ Threads (``scene.render.threads``) sizes the bake's worker threads;
    ``HALO_ADDON_THREADS`` overrides it (the core reads it). The count reaches render_scene."""
    from halo_addon.core import render as core_render
    from halo_addon.core.runtime import THREADS_ENV

    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 25.0)
    scene.render.threads_mode = "FIXED"
    scene.render.threads = 3
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert ops.bake_threads(scene) == 3
    *_, quality, _ = ops.prepare_bake(scene)
    assert quality["threads"] == 3
    seen = []
    real = core_render.render_scene

    def spy(*args, **kwargs):
        seen.append(kwargs.get("threads"))
        return real(*args, **kwargs)

    monkeypatch.setattr(core_render, "render_scene", spy)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    assert seen and set(seen) == {3}
    monkeypatch.setenv(THREADS_ENV, "1")
    assert ops.bake_threads(scene) is None
