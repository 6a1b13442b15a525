"""Frames, angles and map conventions: the single source of truth (DESIGN.md §1).

World frame
    Blender's: right-handed, +Z up.
Sun
    ``sun_dir`` is the unit vector *towards* the sun; light travels along ``-sun_dir``.
    Elevation ``h``; azimuth ``r`` as Blender's Sky Texture ``sun_rotation``, measured from
    +Y towards +X: ``sun_dir = (cos h sin r, cos h cos r, sin h)``.
Viewing direction ``d``
    Where the viewer looks; the light reaching the eye travels along ``-d``. The halo seen
    at angular distance Θ from the sun is light deviated by Θ.
Equirect maps
    Blender's environment mapping: ``u = 0.5 - atan2(d.y, d.x) / (2π)`` (+X at the image
    centre), ``v = acos(d.z) / π`` from the top row (top row = zenith).
Crystal frame
    c-axis = +Z; prism faces 0..5 have outward normals at azimuth 60°·k; face 6 is the top
    basal face (+Z), face 7 the bottom one. ``aspect = length / diameter`` with the diameter
    measured vertex to vertex.

Worked rotation check (the ``axes`` rest pose): the crystal's c-axis (0, 0, 1) goes to world
+X and face 0's normal (1, 0, 0) to world +Z, so the paper's axes (x, y, z) = (c-axis,
face-0 normal × c-axis, face-0 normal) coincide with world (X, Y, Z) at rest.
"""

from __future__ import annotations

import numpy as np

#: Number of crystal faces: six prism faces then the top and bottom basal faces.
N_FACES = 8
TOP_FACE = 6
BOTTOM_FACE = 7
#: Outward normal azimuth of prism face k, radians.
PRISM_FACE_AZIMUTH_RAD = np.deg2rad(60.0 * np.arange(6))

#: Default solar disk diameter, degrees (DESIGN §1 / issue 3).
SUN_DISK_DIAMETER_DEG = 0.53


def unit_vector(v, name):
    """``v`` (3 components) normalised; a ValueError naming ``name`` if it is not finite or zero."""
    v = np.asarray(v, dtype=float).reshape(3)
    norm = np.linalg.norm(v)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {v!r}")
    return v / norm


def sun_direction(elevation_rad, azimuth_rad):
    """Unit vector towards the sun in the world frame.

    Parameters
    ----------
    elevation_rad : float or array_like
        Sun elevation above the horizon, radians.
    azimuth_rad : float or array_like
        Blender Sky Texture ``sun_rotation``: from +Y towards +X, radians.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(cos h sin r, cos h cos r, sin h)``.
    """
    h = np.asarray(elevation_rad, dtype=float)
    r = np.asarray(azimuth_rad, dtype=float)
    return np.stack(np.broadcast_arrays(np.cos(h) * np.sin(r), np.cos(h) * np.cos(r), np.sin(h)), axis=-1)


def sun_angles(sun_dir):
    """Inverse of :func:`sun_direction`: ``(elevation_rad, azimuth_rad)`` of unit vectors."""
    d = np.asarray(sun_dir, dtype=float)
    elevation_rad = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
    azimuth_rad = np.arctan2(d[..., 0], d[..., 1])
    return elevation_rad, azimuth_rad


def equirect_uv(d):
    """Blender equirect texture coordinates of directions.

    Parameters
    ----------
    d : array_like, shape (..., 3)
        Unit viewing directions, world frame.

    Returns
    -------
    u, v : ndarray, shape (...)
        ``u`` in [0, 1) from the left edge (+X at u = 0.5), ``v`` in [0, 1] from the top
        (zenith at v = 0). Note Blender's image ``v`` runs bottom-up; rows here are top-down.
    """
    d = np.asarray(d, dtype=float)
    u = 0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi)
    u = np.mod(u, 1.0)
    v = np.arccos(np.clip(d[..., 2], -1.0, 1.0)) / np.pi
    return u, v


def equirect_direction(u, v):
    """Directions at equirect coordinates ``(u, v)`` (inverse of :func:`equirect_uv`)."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    lon = (0.5 - u) * 2.0 * np.pi
    polar = v * np.pi
    s = np.sin(polar)
    return np.stack(np.broadcast_arrays(s * np.cos(lon), s * np.sin(lon), np.cos(polar)), axis=-1)


def equirect_pixel_directions(width, height):
    """Pixel-centre viewing directions of a ``height × width`` equirect map, shape (H, W, 3)."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return equirect_direction(u[None, :], v[:, None])


def equirect_row_solid_angle(width, height):
    """Solid angle of each pixel of an equirect map, per row (steradians), shape (H,).

    Exact: ``(2π / W) · (cos θ_top − cos θ_bottom)`` for the row's polar band; the values
    sum to 4π over the map.
    """
    edges = np.linspace(0.0, np.pi, height + 1)
    return (2.0 * np.pi / width) * (np.cos(edges[:-1]) - np.cos(edges[1:]))


def rotation_x(angle_rad):
    """Right-handed rotation matrices about +X, shape (..., 3, 3)."""
    return _axis_rotation(angle_rad, 0)


def rotation_y(angle_rad):
    """Right-handed rotation matrices about +Y, shape (..., 3, 3)."""
    return _axis_rotation(angle_rad, 1)


def rotation_z(angle_rad):
    """Right-handed rotation matrices about +Z, shape (..., 3, 3)."""
    return _axis_rotation(angle_rad, 2)


def _axis_rotation(angle_rad, axis):
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def rotation_about(axis, angle_rad):
    """Rodrigues rotation matrices about unit ``axis`` (..., 3) by ``angle_rad`` (...)."""
    k = np.asarray(axis, dtype=float)
    a = np.asarray(angle_rad, dtype=float)
    k, a = np.broadcast_arrays(k, a[..., None])
    a = a[..., 0]
    c, s = np.cos(a)[..., None, None], np.sin(a)[..., None, None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1), np.stack([-ky, kx, zero], -1)], -2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + s * K + (1.0 - c) * (K @ K)
