"""Refractive index of ice Ih in the visible (Warren & Brandt 2008).

References
----------
S. G. Warren and R. E. Brandt (2008), "Optical constants of ice from the ultraviolet to the
microwave: A revised compilation", J. Geophys. Res. 113, D14220, doi:10.1029/2007JD009744.
Real part at -7 °C; the imaginary part is negligible for halo optics, so ice is lossless here.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import numpy as np


@lru_cache(maxsize=1)
def _table_warren2008():
    text = resources.files(__package__).joinpath("data/ice_refractive_index_warren_brandt_2008.csv").read_text()
    rows = [line.split(",") for line in text.splitlines() if line and not line.startswith("#") and not line.startswith("wavelength")]
    data = np.array(rows, dtype=float)
    data.setflags(write=False)
    return data[:, 0], data[:, 1]


def wavelength_range_nm():
    """``(min, max)`` wavelength of the tabulated index, nm."""
    wl, _ = _table_warren2008()
    return float(wl[0]), float(wl[-1])


def refractive_index_Warren2008(wavelength_nm):
    """Real refractive index of ice at ``wavelength_nm``, interpolated in the WB2008 table.

    Parameters
    ----------
    wavelength_nm : float or array_like
        Vacuum wavelength, nm; must lie in the table's range (390–780 nm).

    Returns
    -------
    float or ndarray
        Refractive index, same shape as the input.

    Raises
    ------
    ValueError
        If any wavelength is outside the tabulated range or not finite (never clamps).
    """
    wl, n = _table_warren2008()
    x = np.asarray(wavelength_nm, dtype=float)
    bad = ~np.isfinite(x) | (x < wl[0]) | (x > wl[-1])
    if np.any(bad):
        raise ValueError(
            f"wavelength_nm {np.atleast_1d(x)[np.atleast_1d(bad)][0]!r} is outside the ice index table "
            f"({wl[0]:g}-{wl[-1]:g} nm, Warren & Brandt 2008)"
        )
    out = np.interp(x, wl, n)
    return float(out) if out.ndim == 0 else out


refractive_index = refractive_index_Warren2008


def check_refractive_index(n):
    """Validate a refractive index (a finite number > 1); returns it as float."""
    try:
        value = float(n)
    except (TypeError, ValueError):
        raise ValueError(f"refractive_index must be a number > 1, got {n!r}") from None
    if not np.isfinite(value) or value <= 1.0:
        raise ValueError(f"refractive_index must be a finite number > 1, got {n!r}")
    return value
