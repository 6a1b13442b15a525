"""Pure-numpy halo optics: crystal geometry, beam tracing, intensity tables, rendering.

Never imports ``bpy``, ``mathutils`` or ``gpu`` (not even lazily).
"""
