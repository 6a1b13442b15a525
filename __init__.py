"""Blender extension entry point: the add-on lives in the ``halo_addon`` package."""
from .halo_addon import register, unregister  # noqa: F401
