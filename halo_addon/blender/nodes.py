"""The World shader that adds the baked halo to whatever the World already shows.

One node group per World (``Halo <world>``) holds everything; in the World's own tree a single
group node (``Halo Group``, inside the frame ``Halo Frame``) sits between the user's surface
shader and the active World Output. The user's nodes are never deleted or changed; every node
of ours is got-or-created by its ``Halo …`` name and linked by socket identifier, so building
twice gives the same tree.

Inside the group (DESIGN §1): view direction ``d = −Geometry.Incoming``, turned about +Z by
the sun azimuth (the map is baked for the sun at +Y), looked up in the packed equirect map
through an Environment Texture node (Blender's own equirect mapping, pinned by a render test),
scaled by strength × sun irradiance × sun colour and added, through a Light Path
"Is Camera Ray" mix when the halo should not light the scene. An animated-sun bake stacks
one map per elevation in the image and looks two neighbours up by hand (``STACK_NODES``).
"""

import bpy
import numpy as np

from . import sun as sun_mod

GROUP_NODE = "Halo Group"
FRAME_NODE = "Halo Frame"
PREFIX = "Halo"


def group_name(world):
    return f"Halo {world.name}"


def image_name(world):
    return f"Halo {world.name}"


def ensure_world(scene):
    """The scene's World with nodes on; created (and a flat-colour tree kept) when missing."""
    world = scene.world
    if world is None:
        world = bpy.data.worlds.new("World")
        scene.world = world
    if not world.use_nodes:
        colour = tuple(world.color)
        world.use_nodes = True
        background = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"), None)
        if background is not None:
            background.inputs["Color"].default_value = colour + (1.0,)
    return world


def _socket(sockets, key):
    """A socket by identifier (unique) or, failing that, by name."""
    for s in sockets:
        if s.identifier == key:
            return s
    return sockets[key]


def _node(tree, name, bl_idname, location=(0.0, 0.0)):
    node = tree.nodes.get(name)
    if node is not None and node.bl_idname != bl_idname:
        tree.nodes.remove(node)
        node = None
    if node is None:
        node = tree.nodes.new(bl_idname)
        node.name = name
        node.label = name
        node.location = location
    return node


def _link(tree, from_node, from_key, to_node, to_key):
    """Link so that ``to`` has exactly this one incoming link (idempotent)."""
    out = _socket(from_node.outputs, from_key)
    inp = _socket(to_node.inputs, to_key)
    for link in list(inp.links):
        if link.from_socket != out:
            tree.links.remove(link)
    if not inp.links:
        tree.links.new(out, inp)


def _unlink(tree, node, key):
    for link in list(_socket(node.inputs, key).links):
        tree.links.remove(link)


def _ensure_interface(tree):
    names = {(item.in_out, item.name) for item in tree.interface.items_tree if item.item_type == "SOCKET"}
    if ("INPUT", "Shader") not in names:
        tree.interface.new_socket(name="Shader", in_out="INPUT", socket_type="NodeSocketShader")
    if ("OUTPUT", "Shader") not in names:
        tree.interface.new_socket(name="Shader", in_out="OUTPUT", socket_type="NodeSocketShader")


#: Nodes of the stacked (animated-sun) look-up; removed again for a single-elevation bake.
STACK_NODES = (
    "Halo Separate", "Halo Atan2", "Halo U", "Halo Acos", "Halo V", "Halo Slice", "Halo Slice Floor",
    "Halo Slice Up", "Halo Slice Next", "Halo Slice T", "Halo V0 Offset", "Halo V0", "Halo V1 Offset",
    "Halo V1", "Halo UV0", "Halo UV1", "Halo Texture 0", "Halo Texture 1", "Halo Slice Mix",
)


def build_group(world, image, sun, stack=None):
    """Get or create the halo node group of ``world`` and wire it for ``sun``; returns it.

    ``stack = (lowest_elevation_rad, step_rad, count)`` describes an image of ``count``
    equirect maps stacked bottom-up (an animated sun); ``None`` or ``count == 1`` is one map.
    """
    tree = bpy.data.node_groups.get(group_name(world))
    if tree is None or tree.bl_idname != "ShaderNodeTree":
        tree = bpy.data.node_groups.new(group_name(world), "ShaderNodeTree")
    _ensure_interface(tree)
    n = tree.nodes
    gin = _node(tree, "Halo Input", "NodeGroupInput", (-1200, 0))
    gout = _node(tree, "Halo Output", "NodeGroupOutput", (400, 0))
    geometry = _node(tree, "Halo Geometry", "ShaderNodeNewGeometry", (-1200, -200))
    view = _node(tree, "Halo View", "ShaderNodeVectorMath", (-1000, -200))
    view.operation = "SCALE"
    _socket(view.inputs, "Scale").default_value = -1.0
    rotate = _node(tree, "Halo Rotate", "ShaderNodeVectorRotate", (-800, -200))
    rotate.rotation_type = "Z_AXIS"
    rotate.invert = False
    texture = _node(tree, "Halo Texture", "ShaderNodeTexEnvironment", (-600, -200))
    texture.projection = "EQUIRECTANGULAR"
    # DESIGN §5: EEVEE mip-maps Linear look-ups of small images badly; the map is smooth at
    # its own resolution, so Linear is right for Cycles and acceptable for EEVEE's 2-D look-up.
    texture.interpolation = "Linear"
    texture.image = image
    colour = _node(tree, "Halo Sun Colour", "ShaderNodeVectorMath", (-350, -200))
    colour.operation = "MULTIPLY"
    irradiance = _node(tree, "Halo Irradiance", "ShaderNodeMath", (-600, -450))
    irradiance.operation = "MULTIPLY"
    scale = _node(tree, "Halo Scale", "ShaderNodeVectorMath", (-150, -200))
    scale.operation = "SCALE"
    background = _node(tree, "Halo Background", "ShaderNodeBackground", (0, -200))
    _socket(background.inputs, "Strength").default_value = 1.0
    light_path = _node(tree, "Halo Light Path", "ShaderNodeLightPath", (0, 150))
    mix = _node(tree, "Halo Camera Mix", "ShaderNodeMixShader", (200, -100))
    add = _node(tree, "Halo Add", "ShaderNodeAddShader", (300, 0))

    _link(tree, geometry, "Incoming", view, "Vector")
    _link(tree, view, "Vector", rotate, "Vector")
    _link(tree, rotate, "Vector", texture, "Vector")
    _link(tree, colour, "Vector", scale, "Vector")
    _link(tree, irradiance, "Value", scale, "Scale")
    _link(tree, scale, "Vector", background, "Color")
    _link(tree, background, "Background", mix, "Shader_001")
    _link(tree, gin, "Shader", add, "Shader")
    _link(tree, mix, "Shader", add, "Shader_001")
    _link(tree, add, "Shader", gout, "Shader")

    if stack is not None and stack[2] > 1:
        texture.image = None
        _build_stack_lookup(tree, image, world, sun, *stack)
    else:
        for name in STACK_NODES:
            if name in tree.nodes:
                if name == "Halo Slice":
                    tree.driver_remove('nodes["Halo Slice"].outputs[0].default_value')
                tree.nodes.remove(tree.nodes[name])
        _link(tree, texture, "Color", colour, "Vector")
    sun_mod.add_azimuth_driver(tree, 'nodes["Halo Rotate"].inputs["Angle"].default_value', world, sun)
    sun_mod.add_irradiance_driver(tree, 'nodes["Halo Irradiance"].inputs[0].default_value', world, sun, world.halo.sun_irradiance)
    _wire_sun_colour(tree, world, sun, colour)
    update_live_settings(world, tree)
    return tree


def _math(tree, name, operation, location, *values):
    node = _node(tree, name, "ShaderNodeMath", location)
    node.operation = operation
    for index, value in enumerate(values):
        if value is not None:
            node.inputs[index].default_value = value
    return node


def _build_stack_lookup(tree, image, world, sun, low_rad, step_rad, count):
    """Equirect (u, v) by hand (DESIGN §1), two neighbouring maps of the stack, blended.

    The slice index ``f = clamp((h − h₀)/Δh, 0, K − 1)`` comes from a simple-expression driver
    on the sun elevation; ``v`` of map k is ``(k + v₁)/K`` with ``v₁ = 1 − acos(z)/π`` (Blender
    image rows run bottom-up). Linear filtering blends neighbouring maps only in the zenith
    and nadir rows.
    """
    import math

    x0, y0 = -600, -900
    rotate = tree.nodes["Halo Rotate"]
    separate = _node(tree, "Halo Separate", "ShaderNodeSeparateXYZ", (x0, y0))
    _link(tree, rotate, "Vector", separate, "Vector")
    atan2 = _math(tree, "Halo Atan2", "ARCTAN2", (x0 + 200, y0))
    _link(tree, separate, "Y", atan2, "Value")
    _link(tree, separate, "X", atan2, "Value_001")
    u = _math(tree, "Halo U", "MULTIPLY_ADD", (x0 + 400, y0), None, -1.0 / (2.0 * math.pi), 0.5)
    _link(tree, atan2, "Value", u, "Value")
    acos = _math(tree, "Halo Acos", "ARCCOSINE", (x0 + 200, y0 - 200))
    _link(tree, separate, "Z", acos, "Value")
    v = _math(tree, "Halo V", "MULTIPLY_ADD", (x0 + 400, y0 - 200), None, -1.0 / math.pi, 1.0)
    _link(tree, acos, "Value", v, "Value")

    slice_node = _node(tree, "Halo Slice", "ShaderNodeValue", (x0, y0 - 400))
    sun_mod.add_elevation_slice_driver(tree, 'nodes["Halo Slice"].outputs[0].default_value', world, sun, low_rad, step_rad, count)
    floor = _math(tree, "Halo Slice Floor", "FLOOR", (x0 + 200, y0 - 400))
    _link(tree, slice_node, "Value", floor, "Value")
    up = _math(tree, "Halo Slice Up", "ADD", (x0 + 400, y0 - 400), None, 1.0)
    _link(tree, floor, "Value", up, "Value")
    nxt = _math(tree, "Halo Slice Next", "MINIMUM", (x0 + 600, y0 - 400), None, float(count - 1))
    _link(tree, up, "Value", nxt, "Value")
    t = _math(tree, "Halo Slice T", "SUBTRACT", (x0 + 400, y0 - 600))
    _link(tree, slice_node, "Value", t, "Value")
    _link(tree, floor, "Value", t, "Value_001")

    textures = []
    for k, index_node in enumerate((floor, nxt)):
        offset = _math(tree, f"Halo V{k} Offset", "DIVIDE", (x0 + 800, y0 - 300 - 200 * k), None, float(count))
        _link(tree, index_node, "Value", offset, "Value")
        vk = _math(tree, f"Halo V{k}", "MULTIPLY_ADD", (x0 + 1000, y0 - 300 - 200 * k), None, 1.0 / count)
        _link(tree, v, "Value", vk, "Value")
        _link(tree, offset, "Value", vk, "Value_002")
        uv = _node(tree, f"Halo UV{k}", "ShaderNodeCombineXYZ", (x0 + 1200, y0 - 300 - 200 * k))
        _link(tree, u, "Value", uv, "X")
        _link(tree, vk, "Value", uv, "Y")
        tex = _node(tree, f"Halo Texture {k}", "ShaderNodeTexImage", (x0 + 1400, y0 - 300 - 250 * k))
        tex.image = image
        tex.interpolation = "Linear"
        tex.extension = "REPEAT"
        _link(tree, uv, "Vector", tex, "Vector")
        textures.append(tex)
    mix = _node(tree, "Halo Slice Mix", "ShaderNodeMix", (x0 + 1650, y0 - 400))
    mix.data_type = "RGBA"
    mix.blend_type = "MIX"
    mix.clamp_factor = True
    _link(tree, t, "Value", mix, "Factor_Float")
    _link(tree, textures[0], "Color", mix, "A_Color")
    _link(tree, textures[1], "Color", mix, "B_Color")
    _link(tree, mix, "Result_Color", tree.nodes["Halo Sun Colour"], "Vector")


def _wire_sun_colour(tree, world, sun, colour):
    """Sun colour factor: the lamp's colour, the Sky sun's measured RGB irradiance, or white."""
    colour_path = 'nodes["Halo Sun Colour"].inputs[1].default_value'
    for index in range(3):
        tree.driver_remove(colour_path, index)
    _unlink(tree, colour, "Vector_001")
    if sun.source == "SKY":
        _socket(colour.inputs, "Vector_001").default_value = sun_mod.measure_sky_sun_irradiance(world, sun)
        return
    if sun.source == "LAMP":
        for index in range(3):
            fcurve = tree.driver_add(colour_path, index)
            driver = fcurve.driver
            driver.type = "SCRIPTED"
            sun_mod._single_prop(driver, "c", "LIGHT", sun.lamp.data, f"color[{index}]")
            driver.expression = "c"
    else:
        _socket(colour.inputs, "Vector_001").default_value = (1.0, 1.0, 1.0)


def update_live_settings(world, tree=None):
    """Settings that need no re-bake: strength, camera-only, the manual sun's azimuth/irradiance."""
    tree = tree or bpy.data.node_groups.get(group_name(world))
    if tree is None or "Halo Irradiance" not in tree.nodes:
        return
    settings = world.halo
    _socket(tree.nodes["Halo Irradiance"].inputs, "Value_001").default_value = float(settings.strength)
    mix = tree.nodes["Halo Camera Mix"]
    if settings.camera_only:
        _link(tree, tree.nodes["Halo Light Path"], "Is Camera Ray", mix, "Fac")
    else:
        _unlink(tree, mix, "Fac")
        _socket(mix.inputs, "Fac").default_value = 1.0
    if settings.sun_source == "MANUAL":
        tree.nodes["Halo Rotate"].inputs["Angle"].default_value = float(settings.sun_azimuth)
        tree.nodes["Halo Irradiance"].inputs[0].default_value = float(settings.sun_irradiance)


def active_world_output(tree):
    """The World Output node Blender renders with (created if there is none)."""
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    for node in outputs:
        if node.is_active_output:
            return node
    if outputs:
        return outputs[0]
    node = tree.nodes.new("ShaderNodeOutputWorld")
    node.location = (300, 0)
    return node


def insert_group(world, group):
    """Put the ``Halo Group`` node between the World's surface shader and its output."""
    tree = world.node_tree
    output = active_world_output(tree)
    frame = _node(tree, FRAME_NODE, "NodeFrame", (output.location.x - 260, output.location.y - 160))
    frame.label = "Halo"
    node = _node(tree, GROUP_NODE, "ShaderNodeGroup", (output.location.x - 220, output.location.y - 200))
    node.node_tree = group
    node.parent = frame
    surface = output.inputs["Surface"]
    upstream = surface.links[0].from_socket if surface.links else None
    if upstream is not None and upstream.node == node:
        return node
    if upstream is not None:
        tree.links.new(upstream, node.inputs["Shader"])
    tree.links.new(node.outputs["Shader"], surface)
    return node


def remove_halo(world):
    """Take the halo out of ``world``: relink the user's shader, delete our nodes, group, image.

    Returns True when anything was removed.
    """
    removed = False
    tree = world.node_tree if world.use_nodes else None
    if tree is not None:
        node = tree.nodes.get(GROUP_NODE)
        if node is not None:
            upstream = node.inputs["Shader"].links[0].from_socket if node.inputs["Shader"].links else None
            targets = [link.to_socket for link in node.outputs["Shader"].links]
            tree.nodes.remove(node)
            if upstream is not None:
                for socket in targets:
                    tree.links.new(upstream, socket)
            removed = True
        frame = tree.nodes.get(FRAME_NODE)
        if frame is not None:
            tree.nodes.remove(frame)
            removed = True
    group = bpy.data.node_groups.get(group_name(world))
    if group is not None:
        if group.animation_data is not None:
            group.animation_data_clear()
        bpy.data.node_groups.remove(group)
        removed = True
    image = bpy.data.images.get(image_name(world))
    if image is not None:
        bpy.data.images.remove(image)
        removed = True
    return removed


def store_image(world, rgb, metadata):
    """Write an (H, W, 3) float map (row 0 = top) into the World's packed float image.

    The image keeps its datablock across re-bakes of the same size, is packed
    into the .blend (float images pack as EXR, DESIGN §5) and carries ``metadata`` (the
    ``halo.*`` keys of DESIGN §1) as custom properties.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    height, width = rgb.shape[:2]
    name = image_name(world)
    image = bpy.data.images.get(name)
    # A packed image's buffer does not follow Image.scale() (measured): a new size is a new image.
    if image is not None and (not image.is_float or image.source not in {"GENERATED", "FILE"} or tuple(image.size) != (width, height)):
        bpy.data.images.remove(image)
        image = None
    if image is None:
        image = bpy.data.images.new(name, width, height, alpha=False, float_buffer=True)
    image.colorspace_settings.name = "Linear Rec.709"
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., :3] = rgb[::-1]  # Blender's pixel rows run bottom-up
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    image.pack()
    for key, value in metadata.items():
        image[key] = value
    return image


def read_image(image):
    """The map of a halo image as (H, W, 3) float32, row 0 = top (the inverse of ``store_image``)."""
    width, height = image.size
    rgba = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(rgba)
    return rgba.reshape(height, width, 4)[::-1, :, :3].copy()


def install(world, rgb, metadata, sun, stack=None):
    """Store the map, build the group and insert it; returns ``(image, group)``."""
    image = store_image(world, rgb, metadata)
    group = build_group(world, image, sun, stack)
    insert_group(world, group)
    return image, group
