"""Blender side of halo_addon: World settings, bake operator, World panel, shader nodes.

:func:`register` adds ``bpy.types.World.halo`` and the classes; :func:`unregister` removes
them again (both run twice in a row without error). An optional handler re-bakes when the
sun elevation changes and the World asks for it (``auto_rebake``).
"""

import bpy

from . import ops, panels, props

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(props.classes + ops.classes + panels.classes)


@bpy.app.handlers.persistent
def _auto_rebake(scene, depsgraph=None):
    """Re-bake a stale halo of a World with ``auto_rebake`` on (never while rendering)."""
    world = scene.world
    if world is None or not world.halo.auto_rebake or not world.halo.bake_method or bpy.app.is_job_running("RENDER"):
        return
    if world.halo.is_stale:
        ops.bake_world(scene)


def register():
    _register_classes()
    bpy.types.World.halo = bpy.props.PointerProperty(type=props.HALO_PG_world_halo, name="Halo")
    for handlers in (bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.frame_change_post):
        if _auto_rebake not in handlers:
            handlers.append(_auto_rebake)


def unregister():
    for handlers in (bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.frame_change_post):
        if _auto_rebake in handlers:
            handlers.remove(_auto_rebake)
    del bpy.types.World.halo
    _unregister_classes()
