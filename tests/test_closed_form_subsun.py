"""The subsun of tilted plates against its closed form (issue 5 §3: where narrow laws strain the
map grid).

External reflection off the upper basal face has a closed form for any tilt law: a plate whose
c-axis h makes the angle i with the sun direction s sends the fraction R(i)·A_b·cos i / A(h) of
the light it intercepts to the sky direction s − 2(s·h)h, and the reflection maps axis solid angle
onto sky solid angle with the Jacobian 4 cos i. Weighting orientations by their cross-section
A(h) (DESIGN §1 normalisation), the phase function is ``p_axis(h) R(i) A_b / (4 ⟨A⟩)``. The
reference here integrates that by quadrature — equal-mass tilt quantiles × uniform axis azimuths ×
sunflower points over the solar disk around each reflected direction — and bins the points at the
map's pixels: pixel means of the disk-convolved phase function, with no grid of its own. The
renderer's own pieces (Fresnel aside, which tests/test_optics.py checks against published
values) are not used. The mean cross-section averages the turn about the c-axis exactly
(three prism-face pairs give (6/π)·A_prism·sin γ).

The renderer is compared in a cap around the subsun that holds its light and none of the
prism faces' reflections (which stay at the sun's elevation ± twice the tilt).
"""

import math

import numpy as np
import pytest

from halo_addon.core.conventions import equirect_pixel_directions, equirect_row_solid_angle, equirect_uv, sun_direction
from halo_addon.core.crystal import HexPrism
from halo_addon.core.optics import fresnel_reflectance
from halo_addon.core.orientation import normal_quantile
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality, render_table
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun

N_ICE = 1.31
ASPECT = 0.2
DISK_RAD = math.radians(0.53)
#: The standard metric's pixels (DESIGN §4).
SIZE = (1440, 720)
#: Quadrature of the reference: tilt quantiles, axis azimuths, points over the disk. Against a
#: run with 2× the points each way (724 × 724 × 256) the window's L1 is 0.30 % at (1°, 20°) and
#: 0.70 % at (0.5°, 10°): the reference's own error, inside the tolerances below.
TILTS, AZIMUTHS, DISK_POINTS = 512, 512, 128


def subsun_closed_form(sigma_rad, elevation_rad, width, height):
    """Pixel means (1/sr) of the disk-convolved subsun of plates, and its total power."""
    s = sun_direction(elevation_rad, math.radians(90.0))
    crystal = HexPrism(ASPECT)
    a_basal, a_prism = float(crystal.face_areas[6]), float(crystal.face_areas[0])
    u = (np.arange(TILTS) + 0.5) / TILTS
    tau = sigma_rad * normal_quantile(0.5 * (1.0 + u))  # the half-normal law, equal mass
    psi = 2.0 * np.pi * (np.arange(AZIMUTHS) + 0.5) / AZIMUTHS
    st, ct = np.sin(tau)[:, None], np.cos(tau)[:, None]
    h = np.stack(np.broadcast_arrays(st * np.cos(psi), st * np.sin(psi), ct), axis=-1).reshape(-1, 3)
    cos_i = h @ s
    sin_i = np.sqrt(np.maximum(1.0 - cos_i * cos_i, 0.0))
    mean_area = float(np.mean(a_prism * (6.0 / np.pi) * sin_i + a_basal * np.abs(cos_i)))
    w = fresnel_reflectance(cos_i, N_ICE) * a_basal * np.maximum(cos_i, 0.0) / (mean_area * h.shape[0])
    v = s[None, :] - 2.0 * cos_i[:, None] * h
    t1 = np.cross(v, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(v, t1)
    k = np.arange(DISK_POINTS) + 0.5
    cos_r = 1.0 - (1.0 - math.cos(0.5 * DISK_RAD)) * k / DISK_POINTS  # equal solid angle
    sin_r = np.sqrt(1.0 - cos_r * cos_r)
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    power = np.zeros(width * height)
    for j in range(DISK_POINTS):
        d = cos_r[j] * v + sin_r[j] * (math.cos(phi[j]) * t1 + math.sin(phi[j]) * t2)
        uu, vv = equirect_uv(d)
        x = np.minimum((uu * width).astype(np.int64), width - 1)
        y = np.minimum((vv * height).astype(np.int64), height - 1)
        power += np.bincount(y * width + x, weights=w, minlength=width * height)
    density = power.reshape(height, width) / (DISK_POINTS * equirect_row_solid_angle(width, height)[:, None])
    return density, float(w.sum()), s


#: (tilt σ, sun elevation) in degrees, and the window L1 the renderer must stay within, per
#: integrator (0.5° tables). Measured 2026-12-25 at the 3× grid (render_table.DEFAULT_SUPERSAMPLE)
#: with the splats' blur taken out (TableQuality.splat_deblur, the default): lattice 1.17 % /
#: 0.45 %, cone 1.66 % / 0.92 %; with the blur kept 3.37 / 1.06 % and 3.74 / 1.32 % (2026-12-22:
#: 3.14 / 0.94, 3.52 / 1.27), on the former 2× grid 6.8 / 2.0 and 6.8 / 2.3 %, deblurred there
#: 2.5 / 0.77 %. Tolerances: the measured value plus the reference's own error (above) and the
#: lattice's noise at 2^18 (0.1 %).
CASES = {(0.5, 10.0): {"lattice": 0.020, "cone": 0.025}, (1.0, 20.0): {"lattice": 0.0085, "cone": 0.0125}}
#: The window's power against the closed form's (table cells at 0.5°: the power gradient's
#: first-order model; measured within 6e-5).
POWER_RTOL = 1e-3


@pytest.mark.parametrize("sigma_deg,elevation_deg", sorted(CASES))
def test_subsun_matches_its_closed_form(sigma_deg, elevation_deg):
    width, height = SIZE
    ref, _, s = subsun_closed_form(math.radians(sigma_deg), math.radians(elevation_deg), width, height)
    omega = equirect_row_solid_angle(width, height)[:, None] * np.ones((1, width))
    subsun = np.array([s[0], s[1], -s[2]])
    window = (equirect_pixel_directions(width, height) @ subsun) > math.cos(math.radians(10.0 * sigma_deg + 1.0))
    ref_power = float((ref * omega)[window].sum())
    scene = Scene(sun=Sun(math.radians(elevation_deg), math.radians(90.0), DISK_RAD),
                  populations=(Population(ASPECT, Orientation("plate", math.radians(sigma_deg)), 1.0),),
                  optics=Optics(refractive_index=N_ICE), path_filter=("reflection",))
    errors = {}
    for integrator, deblur in [(k, True) for k in CASES[sigma_deg, elevation_deg]] + [("lattice", False)]:
        q = TableQuality("test", 0.5, 1 << 18 if integrator == "lattice" else 1, integrator, splat_deblur=deblur)
        m = render_table(scene, EquirectProjection(width, height), [N_ICE], quality=q).maps[0].astype(np.float64)
        assert np.all(np.isfinite(m))
        power = float((m * omega)[window].sum())
        err = errors[integrator, deblur] = float(np.abs(m - ref)[window] @ omega[window]) / ref_power
        print(f"σ {sigma_deg}° sun {elevation_deg}° {integrator} deblur {deblur}: window L1 {100 * err:.3f} %, "
              f"power ratio {power / ref_power:.6f}")
        assert power == pytest.approx(ref_power, rel=POWER_RTOL)
        if deblur:
            assert err < CASES[sigma_deg, elevation_deg][integrator], (integrator, err)
    # the splats' blur is what most of the lattice's error was: kept, the window's error is 2.3× or more
    assert errors["lattice", False] > 2.0 * errors["lattice", True]
