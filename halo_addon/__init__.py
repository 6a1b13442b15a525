"""halo_addon: physically based ice-crystal halos for Blender skies.

Nothing from Blender is imported at module level, so ``import halo_addon.core`` works
anywhere numpy does; ``register()`` pulls in :mod:`halo_addon.blender` lazily.
"""

__version__ = "0.1.0"


def register():
    from .blender import register as _register

    _register()


def unregister():
    from .blender import unregister as _unregister

    _unregister()
