"""The main job: a Nishita sky with a Sun lamp at 20°, a baked 22° + 46° halo, a Cycles PNG.

Run from the repository root (no Blender install needed: the ``bpy`` wheel renders)::

    .venv/bin/python examples/sky_scene.py                 # -> out/sky_scene.png (+ .blend)
    .venv/bin/python examples/sky_scene.py --output /tmp/sky.png --size 320 180 --samples 8

The scene: a Nishita Sky Texture (sun disc on) with the Sun lamp pointing the same way, a
camera at the origin looking at the sun through a wide 100° lens, the add-on's default
populations (random columns: the 22° and 46° halos) baked for the lamp, then rendered with
Cycles (CPU, AgX view) to a PNG. The baked file is saved next to the PNG, so
``blender -b out/sky_scene.blend -f 1`` renders the same sky without the add-on.
"""

import argparse
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUN_ELEVATION_DEG = 20.0
SUN_AZIMUTH_DEG = 30.0
CAMERA_FOV_DEG = 100.0
#: Irradiance of the Sun lamp, Blender units (W/m²): the Nishita sun disc of this sky (20°,
#: default air/dust/ozone, ``sun_intensity`` 1) integrated over a 96 px render of the disc
#: gives 97 (measured headless with Cycles, Blender 4.5), so halo and sky share one sun.
SUN_STRENGTH_W_M2 = 97.0
#: The artist's optical-depth knob: the fraction of sunlight the crystals scatter.
HALO_STRENGTH = 0.1


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default=os.path.join(ROOT, "out", "sky_scene.png"), help="PNG to write (default: out/sky_scene.png)")
    parser.add_argument("--size", type=int, nargs=2, default=(960, 540), metavar=("W", "H"))
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--quality", choices=("PREVIEW", "FINAL"), default="FINAL")
    parser.add_argument("--monochrome", action="store_true", help="one wavelength instead of 8 (faster)")
    parser.add_argument("--preset", default=None, metavar="KEY",
                        help="crystal preset instead of the default 22° + 46° halos (e.g. TANGENT_ARCS, PARRY_ARCS; "
                             "the panel's Crystals presets)")
    parser.add_argument("--integrator", choices=("LATTICE", "CONE", "CONE_COLUMNS"), default="LATTICE",
                        help="Quality ▸ Integrator (CONE: plate and column crystals without orientation grain; "
                             "CONE_COLUMNS: the cone for columns, the lattice for plates and the rest)")
    parser.add_argument("--no-blend", action="store_true", help="do not save the .blend next to the PNG")
    return parser.parse_args(argv)


def build_scene(bpy):
    """Nishita sky, Sun lamp and camera in an empty file; returns the scene."""
    import mathutils

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    h, r = math.radians(SUN_ELEVATION_DEG), math.radians(SUN_AZIMUTH_DEG)

    world = bpy.data.worlds.new("Sky")
    scene.world = world
    world.use_nodes = True
    tree = world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    sky.name = "Sky Texture"
    sky.sky_type = "NISHITA"
    sky.sun_elevation, sky.sun_rotation, sky.sun_disc = h, r, True
    sky.location = (-300, 300)
    tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])

    light = bpy.data.lights.new("Sun", "SUN")
    light.energy = SUN_STRENGTH_W_M2
    light.angle = sky.sun_size
    lamp = bpy.data.objects.new("Sun", light)
    scene.collection.objects.link(lamp)
    # +Z of the lamp points at the sun (DESIGN §1): tilt about X by h − 90°, turn about Z by −r.
    lamp.rotation_euler = (h - math.pi / 2, 0.0, -r)

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.angle = math.radians(CAMERA_FOV_DEG)
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    sun_dir = mathutils.Vector((math.cos(h) * math.sin(r), math.cos(h) * math.cos(r), math.sin(h)))
    cam.rotation_euler = sun_dir.to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam

    halo = world.halo
    halo.strength = HALO_STRENGTH
    halo.spectral = True
    halo.wavelength_count = 8
    return scene


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    # A Blender user folder of its own (git-ignored): keeps the user's Blender untouched and the
    # halo tables cached between runs (the first run bakes them: 29 s on two cores, 2026-12-22).
    os.environ.setdefault("BLENDER_USER_RESOURCES", os.path.join(ROOT, ".cache", "blender_user"))
    sys.path.insert(0, ROOT)
    import bpy

    import halo_addon

    halo_addon.register()
    scene = build_scene(bpy)
    if args.preset is not None:
        from halo_addon.blender.ops import PRESETS

        keys = [p[0] for p in PRESETS]
        if args.preset not in keys:
            raise SystemExit(f"unknown preset {args.preset!r}; choose one of {', '.join(keys)}")
        bpy.ops.halo.preset(preset=args.preset)
    scene.world.halo.quality = args.quality
    scene.world.halo.spectral = not args.monochrome
    scene.world.halo.integrator = args.integrator

    started = time.perf_counter()
    if bpy.ops.halo.bake() != {"FINISHED"}:
        raise SystemExit("bake failed")
    print(f"baked in {time.perf_counter() - started:.1f} s: {scene.world.halo.bake_info}")

    render = scene.render
    render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = False
    render.resolution_x, render.resolution_y = args.size
    render.resolution_percentage = 100
    render.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "AgX"
    scene.view_settings.exposure = -4.0
    output = os.path.abspath(args.output)
    os.makedirs(os.path.dirname(output), exist_ok=True)
    render.filepath = output
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    print(f"rendered in {time.perf_counter() - started:.1f} s: {output}")
    if not args.no_blend:
        blend = os.path.splitext(output)[0] + ".blend"
        bpy.ops.wm.save_as_mainfile(filepath=blend, compress=True)
        print(f"saved {blend}")
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    # bpy 4.5 can hang in a static destructor at exit (fixed in Blender 5.0): leave at once.
    os._exit(status)
