"""Scrambled Sobol' points: the randomised quasi-Monte Carlo rule of the orientation lattice.

Point k of the sequence is the Sobol' point of index ``gray(k) = k ^ (k >> 1)`` (the
Antonov–Saleev order: the first 2^m points, and every aligned block of 2^m, are the same set
as in the natural order) with the Joe–Kuo (2008) direction numbers, each coordinate then
scrambled by a nested uniform (Owen) scramble seeded per coordinate: the hash-based scramble
of Burley (2020, "Practical hash-based Owen scrambling", JCGT 9(4)) — reverse the bits, apply
the Laine–Karras permutation (each bit flipped by a hash of the bits below it only), reverse
back. A nested scramble keeps the net structure of the points (the first 2^m points put one
point in every elementary box of volume 2^−m the sequence's t-value allows) and makes every
point uniform on [0, 1)^d, so a scrambled render is an unbiased replicate, and two seeds give
independent ones.

Why not the R3 (Kronecker) lattice the renderer used before: its error against a converged map
depends strongly on the shift. Measured on singly oriented columns (σ 1°, sun 25°, 2° table,
720×360, every beam at every orientation), differences between pairs of three shifted replicates:
R3 30.3 / 10.7 / 27.1 % at 2^17 orientations, 3.6–5.7 % at 2^19, 1.2–2.4 % at 2^21; scrambled
Sobol' 11.9–12.0 %, 5.2–5.3 %, 2.1–2.2 % (same mean at 2^19–2^21, far smaller spread): noise
estimates built on replicate differences (the auto probe) are only as good as that spread.

Subsets: a tier of faint beams evaluated at every s-th orientation must use a *prefix* of the
sequence (points 0 … N/s − 1, themselves a net), never the indices ≡ 0 mod s, which for a
digital sequence all share their leading digits (they crowd into one interval of width 1/s).
A spectral render's wavelengths take the points whose last coordinate falls in their bin:
for L a power of two such a bin is a net in the other coordinates.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Joe & Kuo (2008), file new-joe-kuo-6.21201, dimensions 2–8: (degree s, coefficients a,
#: initial direction numbers m_1 … m_s). Dimension 1 is the van der Corput sequence.
JOE_KUO = ((1, 0, (1,)), (2, 1, (1, 3)), (3, 1, (1, 3, 1)), (3, 2, (1, 1, 1)), (4, 1, (1, 1, 3, 3)),
           (4, 4, (1, 3, 5, 13)), (5, 2, (1, 1, 5, 5, 17)))
#: Digits per coordinate (points are k · 2^−32 plus half a digit).
BITS = 32
#: Most coordinates the direction numbers above give.
MAX_DIMS = len(JOE_KUO) + 1


@lru_cache(maxsize=None)
def direction_numbers(dims):
    """``(dims, BITS)`` uint32: direction number v_j of coordinate d, scaled to 32 bits."""
    if not 1 <= dims <= MAX_DIMS:
        raise ValueError(f"dims must be 1 … {MAX_DIMS}, got {dims!r}")
    v = np.zeros((dims, BITS), dtype=np.uint64)
    v[0] = [1 << (BITS - 1 - j) for j in range(BITS)]
    for d in range(1, dims):
        s, a, m = JOE_KUO[d - 1]
        row = [m[j] << (BITS - 1 - j) for j in range(s)]
        for j in range(s, BITS):
            x = row[j - s] ^ (row[j - s] >> s)
            for k in range(1, s):
                if (a >> (s - 1 - k)) & 1:
                    x ^= row[j - k]
            row.append(x)
        v[d] = row
    out = v.astype(np.uint32)
    out.setflags(write=False)
    return out


def sobol_digits(start, n, dims):
    """Points ``start … start + n − 1`` (Gray-code order) of the unscrambled sequence, (n, dims) uint32."""
    start, n = int(start), int(n)
    if start < 0 or n < 0 or start + n > 1 << BITS:
        raise ValueError(f"points {start} … {start + n - 1} are outside the sequence's 2^{BITS}")
    v = direction_numbers(dims)
    out = np.empty((n, dims), dtype=np.uint32)
    if n == 0:
        return out
    out[0] = sobol_digits_at([start], dims)[0]
    if n > 1:
        # Point k+1 = point k XOR v[ctz(k+1)]: one accumulated XOR per coordinate.
        k = np.arange(start + 1, start + n, dtype=np.int64)
        ctz = np.log2((k & -k).astype(np.float64)).astype(np.intp)  # exact for powers of two
        out[1:] = v[:, ctz].T
        np.bitwise_xor.accumulate(out, axis=0, out=out)
    return out


def sobol_digits_at(index, dims, axes=None):
    """Points number ``index`` (an int array, Gray-code order as :func:`sobol_digits`) of the
    unscrambled sequence, coordinates ``axes`` (default all): (n, len(axes)) uint32.

    For scattered indices (a wavelength's bin): one pass per digit of the largest index.
    """
    v = direction_numbers(dims)
    if axes is not None:
        v = v[list(axes)]
    i = np.asarray(index, dtype=np.int64)
    if i.size and (i.min() < 0 or i.max() >= 1 << BITS):
        raise ValueError(f"indices must be in 0 … 2^{BITS} − 1")
    g = i ^ (i >> 1)
    out = np.zeros((i.size, v.shape[0]), dtype=np.uint32)
    top = int(g.max()).bit_length() if g.size else 0
    for j in range(top):
        on = ((g >> j) & 1).astype(np.uint32)
        out ^= on[:, None] * v[None, :, j]
    return out


def _reverse_bits(x):
    x = ((x >> 1) & np.uint32(0x55555555)) | ((x & np.uint32(0x55555555)) << 1)
    x = ((x >> 2) & np.uint32(0x33333333)) | ((x & np.uint32(0x33333333)) << 2)
    x = ((x >> 4) & np.uint32(0x0F0F0F0F)) | ((x & np.uint32(0x0F0F0F0F)) << 4)
    x = ((x >> 8) & np.uint32(0x00FF00FF)) | ((x & np.uint32(0x00FF00FF)) << 8)
    return (x >> 16) | (x << 16)


def owen_scramble(x, seed):
    """Nested uniform scramble of 32-bit digits ``x`` (uint32 array) with ``seed`` (Burley 2020)."""
    x = _reverse_bits(np.asarray(x, dtype=np.uint32))
    with np.errstate(over="ignore"):
        x += np.uint32(seed)
        x ^= x * np.uint32(0x6C50B47C)
        x ^= x * np.uint32(0xB82F1E52)
        x ^= x * np.uint32(0xC7AFE638)
        x ^= x * np.uint32(0x8D22F6E6)
    return _reverse_bits(x)


def scrambled_sobol(start, n, dims, seeds, axes=None, index=None):
    """Points ``start … start + n − 1`` of the scrambled sequence in [0, 1)^dims, (n, dims) float64.

    ``seeds``: one integer per coordinate (its scramble); equal seeds give equal points.
    ``axes``: only these coordinates (columns in that order). ``index``: these point numbers
    instead of the run from ``start`` (``n`` is then ignored).
    """
    seeds = np.asarray(seeds, dtype=np.uint64).reshape(-1)
    if seeds.size != dims:
        raise ValueError(f"seeds must have one entry per coordinate ({dims}), got {seeds.size}")
    axes = list(range(dims)) if axes is None else list(axes)
    if index is None:
        digits = sobol_digits(start, n, dims)[:, axes]
    else:
        digits = sobol_digits_at(index, dims, axes)
    return scramble_digits(digits, seeds, axes)


def scramble_digits(digits, seeds, axes):
    """Points in [0, 1) from unscrambled digits (n, len(axes)) uint32 of coordinates ``axes``,
    each scrambled with its seed (``seeds``: one per coordinate of the sequence), float64."""
    seeds = np.asarray(seeds, dtype=np.uint64).reshape(-1)
    axes = list(axes)
    out = np.empty(digits.shape, dtype=np.float64)
    for c, d in enumerate(axes):
        out[:, c] = owen_scramble(digits[:, c], int(seeds[d]) & 0xFFFFFFFF)
    out += 0.5
    out *= 2.0 ** -BITS
    return out
