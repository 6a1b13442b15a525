"""Spectral colour: published matrices and chromaticities, Planck's law, white balance, bad input."""

import numpy as np
import pytest

from halo_addon.core import spectrum
from halo_addon.core.spectrum import (
    XYZ_TO_REC709,
    band_xyz,
    blackbody_spectral_radiance,
    cie1931_cmf,
    ring_edge_colour_error,
    spectral_rgb_weights,
    spread_wavelengths_nm,
)

#: Float64 rounding in sums of a few hundred terms.
ROUNDING = 1e-12
#: IEC 61966-2-1 prints its RGB→XYZ matrix to 4 decimals: half a unit of the last digit.
IEC_FORWARD_ABS = 5e-5
#: IEC 61966-2-1's XYZ→RGB matrix is the inverse of its *rounded* forward matrix (4 decimals),
#: which moves entries by up to ~4e-4 from the exact inverse of the BT.709/D65 primaries.
IEC_INVERSE_ABS = 5e-4
#: CIE spectral-locus xy (CIE 015 tables) vs a 1 nm band mean of the linearly interpolated 5 nm CMF.
LOCUS_XY_ABS = 2e-3
#: Kim et al. (2002) cubic-spline Planckian locus is accurate to ~1e-4 in xy; the 390–780 nm
#: cut moves the sun by a further 2e-4.
PLANCKIAN_XY_ABS = 5e-4
#: Wien peak located on a 0.01 nm grid.
WIEN_NM_ABS = 0.02


def xy(xyz):
    xyz = np.asarray(xyz)
    return xyz[..., :2] / xyz.sum(axis=-1, keepdims=True)


def test_rec709_matrix_matches_the_published_srgb_matrices():
    iec_rgb_to_xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    iec_xyz_to_rgb = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
    np.testing.assert_allclose(np.linalg.inv(XYZ_TO_REC709), iec_rgb_to_xyz, atol=IEC_FORWARD_ABS)
    np.testing.assert_allclose(XYZ_TO_REC709, iec_xyz_to_rgb, atol=IEC_INVERSE_ABS)
    # D65 white (x, y) = (0.3127, 0.3290), Y = 1 maps to RGB = 1.
    d65 = np.array([0.3127 / 0.3290, 1.0, (1 - 0.3127 - 0.3290) / 0.3290])
    np.testing.assert_allclose(XYZ_TO_REC709 @ d65, 1.0, atol=ROUNDING)


def test_wien_peak_at_5778_k():
    lam = np.arange(480.0, 520.0, 0.01)
    peak = lam[np.argmax(blackbody_spectral_radiance(lam, 5778.0))]
    assert peak == pytest.approx(2.897771955e6 / 5778.0, abs=WIEN_NM_ABS)  # Wien b = 2.898e-3 m·K: 501.5 nm


def test_planck_integrates_to_stefan_boltzmann():
    """π ∫ B_λ dλ = σ T⁴ with σ = 5.670374419e-8 W m⁻² K⁻⁴ (CODATA 2018)."""
    lam = np.geomspace(50.0, 1e6, 200001)
    total = np.pi * np.trapz(blackbody_spectral_radiance(lam, 5778.0), lam)
    assert total == pytest.approx(5.670374419e-8 * 5778.0**4, rel=1e-5)  # trapezoid on a log grid


def test_cmf_reproduces_the_spectral_locus():
    # CIE 1931 chromaticities of monochromatic light (CIE 015:2018 Table).
    locus = {450: (0.1566, 0.0177), 500: (0.0082, 0.5384), 550: (0.3016, 0.6923), 600: (0.6270, 0.3725), 650: (0.7260, 0.2740)}
    lam = spread_wavelengths_nm(390)  # 1 nm bands centred on x.5 nm
    bands = band_xyz(lam)
    for wl, ref in locus.items():
        i = np.argmin(np.abs(lam - (wl + 0.5)))
        # Average the two 1 nm bands either side of wl to centre on it.
        np.testing.assert_allclose(xy(bands[i - 1] + bands[i]), ref, atol=LOCUS_XY_ABS)
    np.testing.assert_allclose(cie1931_cmf(555.0), [0.5120501, 1.0, 0.005749999], rtol=1e-6)  # table row


def test_sun_is_on_the_planckian_locus():
    T = 5778.0
    x = -3.0258469e9 / T**3 + 2.1070379e6 / T**2 + 0.2226347e3 / T + 0.240390  # Kim et al. 2002
    y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    np.testing.assert_allclose(xy(band_xyz([585.0])[0]), [x, y], atol=PLANCKIAN_XY_ABS)


@pytest.mark.parametrize("lam", [[550.0], spread_wavelengths_nm(3), spread_wavelengths_nm(16), [700.0, 391.0, 500.0, 612.5]])
def test_flat_spectrum_is_exactly_grey(lam):
    w = spectral_rgb_weights(lam)
    assert w.shape == (len(lam), 3)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=ROUNDING)
    p = 0.0123
    rgb = (np.full(len(lam), p)[:, None] * w).sum(axis=0)
    np.testing.assert_allclose(rgb, p, rtol=ROUNDING)


def test_input_order_does_not_change_a_bands_weight():
    lam = np.array([700.0, 391.0, 500.0, 612.5])
    order = np.argsort(lam)
    np.testing.assert_allclose(spectral_rgb_weights(lam)[order], spectral_rgb_weights(lam[order]), rtol=ROUNDING)


def test_blue_band_is_bluer_than_red_band():
    lam = spread_wavelengths_nm(39)  # 10 nm bands
    w = spectral_rgb_weights(lam)
    blue = w[np.argmin(np.abs(lam - 450))]
    red = w[np.argmin(np.abs(lam - 650))]
    assert blue[2] > blue[0] and red[0] > red[2]
    assert blue[2] / abs(blue[0]) > red[2] / red[0]
    # Hue walks monotonically round the white point along the (convex) spectral locus.
    xyb = xy(band_xyz(lam))
    hue = np.unwrap(np.arctan2(xyb[:, 1] - 0.3290, xyb[:, 0] - 0.3127))
    i450, i650 = np.argmin(np.abs(lam - 450)), np.argmin(np.abs(lam - 650))
    assert np.all(np.diff(hue[i450 : i650 + 1]) < 0)


def test_spread_wavelengths_are_band_midpoints():
    np.testing.assert_allclose(spread_wavelengths_nm(4), [438.75, 536.25, 633.75, 731.25])
    lower, upper = spectrum.band_edges_nm(spread_wavelengths_nm(4))
    np.testing.assert_allclose(upper - lower, 97.5)


@pytest.mark.parametrize("bad", [[380.0], [550.0, np.nan], [781.0], [500.0, 500.0], [], [[500.0]]])
def test_bad_wavelengths_raise_naming_the_field(bad):
    with pytest.raises(ValueError, match="wavelength_nm"):
        spectral_rgb_weights(bad)


def test_bad_counts_and_temperatures_raise():
    for count in [0, -1, 2.5, True]:
        with pytest.raises(ValueError, match="count"):
            spread_wavelengths_nm(count)
    with pytest.raises(ValueError, match="temperature_k"):
        blackbody_spectral_radiance(500.0, -5.0)


def test_colour_error_of_the_ring_edge_falls_with_wavelength_count():
    err = ring_edge_colour_error([4, 8, 16, 32], reference_count=64)
    l1 = [err[n]["l1"] for n in (4, 8, 16, 32)]
    assert all(b < a for a, b in zip(l1, l1[1:]))
    # Band discretisation is a midpoint rule: doubling the count cuts the error ≥ 3× here.
    assert l1[2] / l1[3] > 3.0
