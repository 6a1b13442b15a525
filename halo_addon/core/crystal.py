"""Hexagonal ice prism geometry in the crystal frame (DESIGN.md §1).

The crystal has diameter 1 (vertex to vertex, so circumradius 0.5) and length ``aspect``.
Face k = 0..5 is the prism face whose outward normal has azimuth 60°·k; face 6 is the top
basal face (+Z) and face 7 the bottom one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from .conventions import N_FACES, PRISM_FACE_AZIMUTH_RAD

#: Circumradius of the hexagon for a crystal of diameter 1.
RADIUS = 0.5
#: Apothem (centre to prism face) for a crystal of diameter 1.
APOTHEM = RADIUS * math.cos(math.pi / 6.0)


def check_aspect(aspect):
    """Validate an aspect ratio (length / diameter); returns it as float."""
    try:
        a = float(aspect)
    except (TypeError, ValueError):
        raise ValueError(f"aspect must be a positive number, got {aspect!r}") from None
    if not math.isfinite(a) or a <= 0.0:
        raise ValueError(f"aspect must be a positive finite number, got {aspect!r}")
    return a


@dataclass(frozen=True)
class HexPrism:
    """A hexagonal prism of diameter 1 and length ``aspect`` (columns > 1, plates < 1).

    Attributes
    ----------
    aspect : float
        Length between the basal faces over the vertex-to-vertex diameter.
    normals : ndarray, shape (8, 3)
        Outward unit face normals.
    offsets : ndarray, shape (8,)
        Plane offsets: face k is ``{x : normals[k]·x = offsets[k]}``.
    face_vertices : tuple of ndarray
        Face polygons, counter-clockwise seen from outside (4 vertices for prism faces, 6
        for basal faces).
    face_areas : ndarray, shape (8,)
        Face areas.
    """

    aspect: float
    normals: np.ndarray = field(init=False, repr=False, compare=False)
    offsets: np.ndarray = field(init=False, repr=False, compare=False)
    face_vertices: tuple = field(init=False, repr=False, compare=False)
    face_areas: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        aspect = check_aspect(self.aspect)
        object.__setattr__(self, "aspect", aspect)
        half = 0.5 * aspect
        normals = np.zeros((N_FACES, 3))
        normals[:6, 0] = np.cos(PRISM_FACE_AZIMUTH_RAD)
        normals[:6, 1] = np.sin(PRISM_FACE_AZIMUTH_RAD)
        normals[6] = (0.0, 0.0, 1.0)
        normals[7] = (0.0, 0.0, -1.0)
        offsets = np.array([APOTHEM] * 6 + [half, half])
        vert_az = np.deg2rad(30.0 + 60.0 * np.arange(6))  # vertex k sits between faces k and k+1
        hx, hy = RADIUS * np.cos(vert_az), RADIUS * np.sin(vert_az)
        faces = []
        for k in range(6):
            a, b = (k - 1) % 6, k  # vertices bounding face k, at azimuth 60k - 30 and 60k + 30
            faces.append(np.array([[hx[a], hy[a], -half], [hx[b], hy[b], -half], [hx[b], hy[b], half], [hx[a], hy[a], half]]))
        faces.append(np.stack([hx, hy, np.full(6, half)], axis=1))
        faces.append(np.stack([hx, hy, np.full(6, -half)], axis=1)[::-1].copy())
        areas = np.array([RADIUS * aspect] * 6 + [1.5 * math.sqrt(3.0) * RADIUS**2] * 2)
        for name, value in (("normals", normals), ("offsets", offsets), ("face_vertices", tuple(faces)), ("face_areas", areas)):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def half_length(self):
        """Half the distance between the basal faces."""
        return 0.5 * self.aspect

    def face_projected_areas(self, towards_light):
        """Projected (lit) area of every face seen from the light, shape (..., 8).

        Parameters
        ----------
        towards_light : array_like, shape (..., 3)
            Unit vectors towards the light source, crystal frame.
        """
        s = np.asarray(towards_light, dtype=float)
        return self.face_areas * np.maximum(s @ self.normals.T, 0.0)

    def cross_section(self, towards_light):
        """Area the crystal intercepts from a parallel beam, shape (...).

        The sum over lit faces of area·cos(incidence): the projected area of a convex body.
        Opposite faces are parallel and equal, so exactly one of each pair is lit: the sum is
        ``Σ_k<3 A_prism |n_k·s| + A_basal |s_z|`` (four normals, not eight).
        """
        s = np.asarray(towards_light, dtype=float)
        x, y = s[..., 0], s[..., 1]
        n = self.normals  # prism normals lie in the basal plane
        out = np.abs(n[0, 0] * x + n[0, 1] * y)
        out += np.abs(n[1, 0] * x + n[1, 1] * y)
        out += np.abs(n[2, 0] * x + n[2, 1] * y)
        out *= self.face_areas[0]
        out += self.face_areas[6] * np.abs(s[..., 2])
        return out

    def mean_cross_section(self):
        """Orientation-averaged cross-section: a quarter of the surface area (Cauchy)."""
        return 0.25 * float(self.face_areas.sum())
