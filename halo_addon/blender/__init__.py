"""Blender side of halo_addon: World settings, bake operator, World panel, shader nodes.

:func:`register` adds ``bpy.types.World.halo`` and the classes; :func:`unregister` removes
them again (both run twice in a row without error). An optional handler re-bakes when the
sun elevation changes and the World asks for it (``auto_rebake``).
"""

import os

import bpy

from . import ops, panels, props

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(props.classes + ops.classes + panels.classes)


@bpy.app.handlers.persistent
def _auto_rebake(scene, depsgraph=None):
    """Re-bake a stale halo of a World with ``auto_rebake`` on (never while rendering)."""
    world = scene.world
    if world is None or not world.halo.auto_rebake or not world.halo.bake_method or ops.BAKE_IN_PROGRESS.active or bpy.app.is_job_running("RENDER"):
        return
    if world.halo.is_stale:
        ops.bake_world(scene)


def table_cache_dir():
    """Where the core caches its tables: the extension's user folder (DESIGN §3), never its own.

    Installed as an extension (``bl_ext.<repo>.<id>``) that is ``extension_path_user``; run from
    a source checkout it is Blender's user data folder ``halo_addon/tables``.
    """
    parts = __package__.split(".")
    if parts[0] == "bl_ext" and len(parts) >= 3:
        return bpy.utils.extension_path_user(".".join(parts[:3]), path="tables", create=True)
    return bpy.utils.user_resource("DATAFILES", path=os.path.join("halo_addon", "tables"), create=True)


def register():
    # The core reads $HALO_CACHE_DIR when it first builds its table cache; a value the user
    # (or a farm) set is kept.
    os.environ.setdefault("HALO_CACHE_DIR", table_cache_dir())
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
