"""``auto`` quality: model no more than the camera will show (DESIGN §3).

From what the camera sees — its angular pixel size and the part of the sky in its view — and a
tolerance on the relative L1 error, choose the equirect map size, the incidence-table cell, the
number of lattice orientations and the wavelengths of a bake:

map resolution
    The halo is blurred by the solar disk (0.53°), so map pixels finer than half the disk add
    little (the shader interpolates between them); coarser than the camera's pixel would blur
    what it shows. The map pixel is the camera pixel, clamped to [disk/2, 1°], and the width a
    multiple of 4 (the baked sun, at azimuth 0, then sits on a pixel edge).
orientations
    The lattice noise of the ``table`` method falls as N^−½ and, per map pixel, as the pixel's
    linear size: ``N = N_REF · (E_REF / tol)² · (P_REF / pixel)²``, with the reference point
    measured on the S2 plates at the standard metric (E_REF at N_REF orientations, 0.25° pixels).
wavelengths
    Dispersion spreads the 22° halo's edge over ~1° (400–700 nm); at a map pixel comparable to
    that, colour needs fewer bands. ``WAVELENGTH_ERROR`` holds the measured L1 colour error of a
    dispersive 22° ring edge against 64 wavelengths (spectrum.ring_edge_colour_error); the
    smallest count within the tolerance is taken, scaled by how much of the edge one pixel
    resolves.
sky region
    The bake is full-sphere (the shader rotates it with the sun's azimuth, so every direction
    may come into view); what the camera's view decides is the resolution above.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

#: Reference lattice error: S2 plates at the standard metric (0.25° pixels), table method (mirror
#: symmetry, 2× splat grid), against 2^21 orientations: 1.14% at 2^17, 0.47% at 2^19.
E_REF = 0.0114
N_REF = 1 << 17
P_REF_DEG = 0.25
#: Measured colour error (L1, relative) of a dispersive 22° halo edge against 64 wavelengths
#: (halo_addon.core.spectrum.ring_edge_colour_error, 0.01° bins with the solar disk).
WAVELENGTH_ERROR = {4: 0.072, 8: 0.024, 12: 0.0083, 16: 0.0045, 24: 0.0021, 32: 0.0010}
#: Bounds on the choices.
MIN_ORIENTATIONS = 1 << 14
MAX_ORIENTATIONS = 1 << 22
MAX_MAP_PIXEL_DEG = 1.0
#: Angular width over which dispersion spreads the 22° halo's inner edge (400 → 700 nm).
DISPERSION_WIDTH_DEG = 0.95


@dataclass(frozen=True)
class CameraView:
    """What a camera sees: horizontal field of view and image size in pixels."""

    fov_rad: float
    width_px: int
    height_px: int

    @property
    def pixel_deg(self):
        return math.degrees(self.fov_rad) / max(self.width_px, 1)


@dataclass(frozen=True)
class AutoPlan:
    """The settings ``auto`` chose, with the reasons in numbers."""

    map_width: int
    map_height: int
    map_pixel_deg: float
    table_resolution_deg: float
    orientations: int
    wavelength_count: int
    tolerance: float
    predicted_lattice_error: float
    predicted_colour_error: float


def plan(camera, tolerance=0.01, disk_diameter_deg=0.53, spectral=True):
    """Choose bake settings for ``camera`` within ``tolerance`` (relative L1).

    Parameters
    ----------
    camera : CameraView
    tolerance : float
        Target relative L1 error of the baked map (e.g. 0.01 = 1 %).
    disk_diameter_deg : float
        Solar disk diameter (the halo's own blur).
    spectral : bool
        Whether colour is wanted at all (monochrome → one wavelength).

    Returns
    -------
    AutoPlan
    """
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and 0.0 < tolerance < 1.0):
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance!r}")
    floor_deg = max(disk_diameter_deg / 2.0, 0.1)
    pixel = float(np.clip(camera.pixel_deg, floor_deg, MAX_MAP_PIXEL_DEG))
    width = int(4 * math.ceil(90.0 / pixel - 1e-6))  # 1e-6: Blender's float32 angles
    height = width // 2
    pixel = 360.0 / width
    n = N_REF * (E_REF / tolerance) ** 2 * (P_REF_DEG / pixel) ** 2
    n = int(np.clip(2 ** math.ceil(math.log2(max(n, 1.0))), MIN_ORIENTATIONS, MAX_ORIENTATIONS))
    predicted = E_REF * math.sqrt(N_REF / n) * (P_REF_DEG / pixel)
    # Tables: the first-order cell model is accurate to ~1e-4 rad at 1° cells; 2° at coarse maps.
    table_res = 1.0 if pixel < 0.5 else 2.0
    if spectral:
        # A pixel as wide as the dispersion band leaves only ~pixel/width of the edge's colour.
        resolved = min(1.0, DISPERSION_WIDTH_DEG / pixel)
        count, colour_error = 1, None
        for c in sorted(WAVELENGTH_ERROR):
            count, colour_error = c, WAVELENGTH_ERROR[c] * resolved
            if colour_error <= tolerance:
                break
    else:
        count, colour_error = 1, 0.0
    return AutoPlan(width, height, pixel, table_res, n, count, float(tolerance), float(predicted), float(colour_error))

