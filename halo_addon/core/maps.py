"""Operations on equirect maps of the whole sphere: solar-disk convolution, blur, binning.

Maps are in Blender's environment mapping (:mod:`.conventions`): ``(H, W)`` or ``(H, W, C)``,
row 0 at the zenith, each pixel the mean of a density (e.g. a phase function in 1/sr) over
the pixel's area. Every operator here works on those pixel means and conserves the integral
``Σ p Ω`` exactly (to rounding) while leaving a constant map constant.

How the sphere convolutions work
--------------------------------
A zonal kernel ``k(γ)`` (γ = angle between two directions) couples output row ``i`` and
input row ``r`` through a function of the longitude difference only, so along each row the
operation is a circular convolution: done with real FFTs along the rows, one kernel
spectrum per (row, row offset) pair, summed over the few row offsets the kernel reaches.
The kernel between two pixels is ``S(ij, rc) = ∫_{pixel ij} ∫_{pixel rc} k(γ(x, y)) dx dy``
(symmetric). Its rows are then rescaled symmetrically, ``S → D S D`` with ``D`` diagonal per
row (symmetric Sinkhorn balancing, a few iterations, converged to 1e-13), so that every
pixel's row sum is exactly its solid angle. The result ``q = S p / Ω`` then keeps a constant
map constant and, because ``S`` is symmetric, conserves ``Σ q Ω = Σ p Ω``. Balancing
changes the kernel by the quadrature error of the row integrals (≪ 1 %).

Rows near the poles need no special case: the spherical law of cosines gives the longitude
half-width of a disk for any pair of latitudes, including caps that contain the pole (half
width π: the whole row).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .runtime import run_blocks

#: Gauss–Legendre nodes per output pixel row (in cos θ) for the disk kernel.
DISK_OUTPUT_NODES = 3
#: Gauss–Legendre nodes per input row, in the cap-edge variable t (θ' = θ + ρ sin t).
DISK_INPUT_NODES = 3
#: Gaussian kernels are cut where they fall below exp(-GAUSS_CUTOFF_SIGMAS² / 2).
GAUSS_CUTOFF_SIGMAS = 5.0


def _as_map(equirect, name="equirect"):
    a = np.asarray(equirect, dtype=float)
    if a.ndim not in (2, 3) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} must have shape (H, W) or (H, W, C), got {a.shape}")
    return a


def _check_angle(value, name):
    v = float(value)
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be a finite angle >= 0 (radians), got {value!r}")
    return v


def _row_geometry(H, W):
    edges = np.linspace(0.0, np.pi, H + 1)
    mu_edges = np.cos(edges)
    omega_row = (2.0 * np.pi / W) * (mu_edges[:-1] - mu_edges[1:])
    return edges, mu_edges, omega_row


def _balance(R, offsets, target):
    """Symmetric Sinkhorn: d with d_i Σ_k R[i,k] d_{i+off_k} = target_i."""
    H = R.shape[0]
    d = np.ones(H)
    for _ in range(200):
        s = np.zeros(H)
        for k, off in enumerate(offsets):
            lo, hi = max(0, -off), min(H, H - off)
            s[lo:hi] += R[lo:hi, k] * d[lo + off : hi + off]
        ratio = target / (d * s)
        d *= np.sqrt(ratio)
        if np.max(np.abs(ratio - 1.0)) < 1e-14:
            break
    return d


#: Output rows per block of :func:`_apply` (bounds its FFT arrays: 9 MB each per channel on the
#: 3× grid's 4322-column rows, instead of the map's 75 MB).
APPLY_BLOCK_ROWS = 256


def _sharpening(H, W, omega_row, a):
    """Coefficients of :func:`_apply`'s pre-sharpening by ``a``: rows ``(c0, c_up, c_down)``
    (H,) each and the along-row factor (W//2 + 1,).

    Along a row (periodic, uniform): the taps (−a, 1 + 2a, −a), in Fourier space
    ``1 + 2a(1 − cos 2πm/W)``. Across rows, in flux form on the masses ``m_r = p_r Ω_r``:
    ``m'_r = m_r + a Σ_{r' = r ± 1} ω_{rr'} (p_r − p_r')`` with ``ω_{rr'} = (Ω_r + Ω_r')/2``
    and none beyond the poles, so every flux leaves one row and enters its neighbour (the total
    is kept exactly) and a constant map stays constant; where Ω is locally uniform these are
    the taps (−a, 1 + 2a, −a) again. Each axis's taps have variance −2a (pixels²)."""
    w_pair = 0.5 * (omega_row[:-1] + omega_row[1:])  # between rows r and r + 1
    up = np.concatenate([[0.0], w_pair]) / omega_row  # neighbour r − 1
    down = np.concatenate([w_pair, [0.0]]) / omega_row  # neighbour r + 1
    along = 1.0 + 2.0 * a * (1.0 - np.cos(2.0 * np.pi * np.arange(W // 2 + 1) / W))
    return 1.0 + a * (up + down), -a * up, -a * down, along


def _apply(p, spectra, offsets, omega_row, threads=None, bin_factor=1, sharpen=0.0):
    """q_i = (1/Ω_i) Σ_k S_hat[i, k] * rfft(p)[i + off_k], back to real space.

    ``spectra`` holds the real kernel spectra of the northern rows only, (H/2, n_offsets, M)
    (all H rows when H is odd): the kernel is symmetric about the equator, so row i ≥ H/2 at
    offset ``off`` is row H − 1 − i at ``−off`` (:func:`_spectra_rows`); numpy multiplies
    complex by real as fast as the float views of spectra stored twice did (2026-12-22: 7.9
    against 7.1 ms per 1080 × 2161 block), at a quarter of the memory with the mirroring.

    Blocks of output rows run on ``threads`` threads (None: :func:`runtime.default_threads`);
    numpy's FFTs and array operations release the GIL, so a render's tail (S6: one per colour
    channel on the 3× grid, after its workers are done) uses both cores: three convolutions of
    a 4320 × 2160 map with 60 % of its rows lit 0.62–0.92 → 0.37–0.49 s wall (2026-12-25, four
    alternating rounds on this 2-core VM). The map is the same for any count (each block is
    computed alone and writes its own rows).

    ``bin_factor`` k > 1: the k × k block means of q (:func:`bin_equirect`), shape (H/k, W/k),
    without q itself. A fine pixel's power is q_i Ω_i = irfft(Q_i), so a block's power is the
    sum over its k rows of the k-column box sums of irfft(Q_i): the rows' spectra are summed and
    the box taken and decimated in Fourier space (:func:`_box_decimated_irfft`), one inverse FFT
    of W/k points per block row instead of k of W, and no fine map (S6's 3× grid: 75 MB per
    channel, then binned).

    ``sharpen`` a > 0: ``p`` is first sharpened by three taps per axis, (−a, 1 + 2a, −a) in
    effect (:func:`_sharpening`: conservative across rows), each block's input rows from their
    spectra and those of their two neighbours: the kernel is applied to a map whose blur of
    variance 2a pixels² per axis is taken out to second order.
    """
    H, W = p.shape[:2]
    k_bin = int(bin_factor)
    if k_bin != bin_factor or k_bin < 1 or H % k_bin or W % k_bin:
        raise ValueError(f"bin_factor must be a positive integer dividing the map size {W}x{H}, got {bin_factor!r}")
    # Channels first so every FFT runs along contiguous memory.
    pc = np.ascontiguousarray(np.moveaxis(p, -1, 0)) if p.ndim == 3 else p[None]
    # Only the rows that hold light, and the output rows within the kernel's reach of them
    # (an oriented halo map is often empty over whole bands of latitude).
    filled = np.flatnonzero(np.any(pc != 0.0, axis=(0, 2)))
    q = np.zeros((pc.shape[0], H // k_bin, W // k_bin))
    if filled.size:
        reach = max(abs(off) for off in offsets)
        r0, r1 = int(filled[0]), int(filled[-1]) + 1
        if sharpen:
            c0, c_up, c_down, along = _sharpening(H, W, omega_row, float(sharpen))
            r0, r1 = max(0, r0 - 1), min(H, r1 + 1)  # the sharpened map's rows that hold light
        o0, o1 = max(0, r0 - reach), min(H, r1 + reach)
        o0, o1 = o0 // k_bin * k_bin, -(-o1 // k_bin) * k_bin  # whole blocks (H is a multiple of k)
        step = -(-APPLY_BLOCK_ROWS // k_bin) * k_bin
        M = W // 2 + 1

        def block(a0):
            """Output rows a0 … from the input rows within the kernel's reach of them: the
            FFTs' arrays stay a block's size (a few per cent more row transforms)."""
            b0 = min(o1, a0 + step)
            ia, ib = max(r0, a0 - reach), min(r1, b0 + reach)
            if ib <= ia:
                return
            tmp = np.empty((b0 - a0, M), dtype=np.complex128)
            if sharpen:
                ja, jb = max(0, ia - 1), min(H, ib + 1)  # the rows and their neighbours
                R = np.fft.rfft(pc[:, ja:jb], axis=-1)
                i = ia - ja  # row ia in R
                n = ib - ia
                P = R[:, i:i + n] * c0[None, ia:ib, None]
                lo = 1 if ia == 0 else 0  # row 0 has no neighbour above (c_up 0)
                P[:, lo:] += R[:, i - 1 + lo:i - 1 + n] * c_up[None, ia + lo:ib, None]
                hi = n - 1 if ib == H else n
                P[:, :hi] += R[:, i + 1:i + 1 + hi] * c_down[None, ia:ia + hi, None]
                P *= along
            else:
                P = np.fft.rfft(pc[:, ia:ib], axis=-1)
            Q = np.zeros((pc.shape[0], b0 - a0, M), dtype=np.complex128)
            for c in range(pc.shape[0]):
                for k, off in enumerate(offsets):
                    # output rows whose input row i + off is one of ia:ib
                    lo, hi = max(a0, ia - off), min(b0, ib - off)
                    for a, b, s_rows in _spectra_rows(spectra, H, k, lo, hi):
                        t = tmp[: b - a]
                        np.multiply(P[c, a + off - ia : b + off - ia], s_rows, out=t)  # complex × real
                        Q[c, a - a0 : b - a0] += t
            if k_bin == 1:
                q[:, a0:b0] = np.fft.irfft(Q, n=W, axis=-1)
            else:
                q[:, a0 // k_bin:b0 // k_bin] = _box_decimated_irfft(Q, W, k_bin)

        run_blocks(block, range(o0, o1, step), threads)  # disjoint rows of q
        if k_bin == 1:
            q[:, o0:o1] /= omega_row[None, o0:o1, None]
        else:
            omega_block = _row_geometry(H // k_bin, W // k_bin)[2]
            q[:, o0 // k_bin:o1 // k_bin] /= omega_block[None, o0 // k_bin:o1 // k_bin, None]
    return np.moveaxis(q, 0, -1).copy() if p.ndim == 3 else q[0]


@lru_cache(maxsize=4)
def _box_fold(W, k):
    """The k-column box's spectrum on W columns, and per (r, j) of the fold onto W/k columns
    the half-spectrum index of frequency j + r·W/k and whether it is the conjugate's."""
    m = np.arange(W // 2 + 1)
    box = np.exp(2j * np.pi * np.outer(m, np.arange(k)) / W).sum(axis=1)
    box.setflags(write=False)
    wc = W // k
    freq = np.arange(wc // 2 + 1)[None, :] + wc * np.arange(k)[:, None]
    conj = freq > W // 2
    index = np.where(conj, W - freq, freq)
    index.setflags(write=False)
    conj.setflags(write=False)
    return box, index, conj


def _box_decimated_irfft(Q, W, k):
    """Sums of k × k pixel blocks of ``irfft(Q, n=W)`` along the last two axes (rows in groups
    of k, columns from 0 in groups of k): the k rows' spectra summed, times the box's spectrum
    (columns kJ … kJ + k − 1), folded onto W/k frequencies (decimation in real space is the sum
    of the spectrum's aliases; those above W/2 are the conjugates of the stored half), and one
    inverse FFT of W/k points."""
    box, index, conj = _box_fold(W, k)
    s = Q.reshape(Q.shape[:-2] + (Q.shape[-2] // k, k, Q.shape[-1])).sum(axis=-2)
    s *= box
    z = np.zeros(s.shape[:-1] + (index.shape[1],), dtype=np.complex128)
    for r in range(k):
        part = s[..., index[r]]
        np.conjugate(part, out=part, where=conj[r])
        z += part
    return np.fft.irfft(z, n=W // k, axis=-1) * (1.0 / k)


def _spectra_rows(spectra, H, k, lo, hi):
    """Output rows ``lo:hi`` of offset slot ``k`` as (a, b, spectra of rows a:b) runs: the
    northern rows stored, the southern ones the mirror images (row H − 1 − i, slot n − 1 − k)."""
    half = spectra.shape[0]
    runs = []
    a, b = lo, min(hi, half)
    if b > a:
        runs.append((a, b, spectra[a:b, k]))
    a = max(lo, half)
    if hi > a:
        n_off = spectra.shape[1]
        runs.append((a, hi, spectra[H - hi:H - a, n_off - 1 - k][::-1]))
    return runs


def _mirror(spectra, offsets):
    """Fill negative row offsets from the positive ones: S(i, -o) = S(i - o, o) (symmetry)."""
    H = spectra.shape[0]
    for k, off in enumerate(offsets):
        if off < 0:
            kp = offsets.index(-off)
            spectra[-off:, k] = spectra[: H + off, kp]


#: Row pairs (output row × offset) per block of the disk kernel's build (bounds its arrays:
#: near the poles a row pair's profile spans the whole row).
KERNEL_BUILD_PAIRS = 64


def _triangle_cdf(x):
    """CDF of the difference u − v of two uniform [0, 1] variables (the triangle on [−1, 1])."""
    x = np.clip(x, -1.0, 1.0)
    return np.where(x < 0.0, 0.5 * (1.0 + x) ** 2, 1.0 - 0.5 * (1.0 - x) ** 2)


def _stored_rows(H):
    """Rows of a kernel's spectra kept: the northern half (the southern ones are their mirror
    images about the equator), all of them when H is odd (its middle row is its own mirror)."""
    return H if H % 2 else H // 2


def _storage(rows, k, H, n_off):
    """Where the spectrum of output row(s) ``rows`` at offset slot ``k`` is kept: (row, slot)."""
    south = rows >= _stored_rows(H)
    return np.where(south, H - 1 - rows, rows), np.where(south, n_off - 1 - k, k)


def _symmetrise(spectra, offsets, H):
    """S ← (S + Sᵀ)/2 in the row-pair layout: S(i, o) and S(i + o, −o) are one pair (rows
    ≥ :func:`_stored_rows` read and written through their mirror images)."""
    n_off = len(offsets)
    for k, off in enumerate(offsets):
        if off <= 0:
            continue
        km = offsets.index(-off)
        i = np.arange(H - off)
        ra, ka = _storage(i, k, H, n_off)
        rb, kb = _storage(i + off, km, H, n_off)
        mean = 0.5 * (spectra[ra, ka] + spectra[rb, kb])
        spectra[ra, ka] = mean
        spectra[rb, kb] = mean


def _finalise(spectra, offsets, omega_row):
    """Balance ``spectra`` (all H rows, or the :func:`_stored_rows` of a kernel symmetric
    about the equator) and return the stored rows, read-only (the layout :func:`_apply` reads)."""
    H = omega_row.size
    half = _stored_rows(H)
    R = spectra[:, :, 0]
    if spectra.shape[0] < H:  # the southern rows' zero frequency, mirrored
        R = np.concatenate([R, R[: H - half][::-1, ::-1]])
    d = _balance(R, offsets, omega_row)
    out = spectra[:half]  # scaled in place: the caller's fresh array
    for k, off in enumerate(offsets):
        lo, hi = max(0, -off), min(half, H - off)
        out[lo:hi, k] *= (d[lo:hi] * d[lo + off : hi + off])[:, None]
        out[:lo, k] = 0.0
        out[hi:, k] = 0.0
    out = np.ascontiguousarray(out)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=3)  # 0.53° sun: 14 MB at 1440x720, 196 MB at 4320x2160 (the 3× grid), 411 MB at 4×
def _disk_spectra(H, W, radius_rad, nodes_out=DISK_OUTPUT_NODES, nodes_in=DISK_INPUT_NODES):
    """Row-pair kernel spectra of a uniform disk: (stored rows, n_offsets, W//2 + 1) — the
    northern half, :func:`_stored_rows` — and offsets."""
    edges, mu_edges, omega_row = _row_geometry(H, W)
    a = 2.0 * np.pi / W
    dtheta = np.pi / H
    kmax = int(np.ceil(radius_rad / dtheta)) + 1
    offsets = tuple(range(-min(kmax, H - 1), min(kmax, H - 1) + 1))
    x, wq = np.polynomial.legendre.leggauss(nodes_out)
    mid = 0.5 * (mu_edges[:-1] + mu_edges[1:])
    half = 0.5 * (mu_edges[:-1] - mu_edges[1:])
    mu = mid[:, None] + half[:, None] * x[None, :]  # (H, g) output nodes in cos θ
    wmu = half[:, None] * wq[None, :]  # weights, sum = Δμ of the row
    theta_out = np.arccos(mu)
    xt, wt = np.polynomial.legendre.leggauss(nodes_in)
    M = W // 2 + 1
    cos_rho = np.cos(radius_rad)
    n_off = len(offsets)
    all_rows = np.arange(H)
    # One entry per (output row, output node, row offset, input node) inside the cap. The
    # input latitude is θ' = θ + ρ sin t over the part of the input row the cap reaches:
    # the half-width h ∝ sqrt(ρ² − (θ' − θ)²) is smooth in t, so Gauss nodes in t resolve
    # the cap's edge that nodes in θ' would not.
    rows, slots, halfw, weight = [], [], [], []
    stored = _stored_rows(H)  # the southern rows are the northern ones' mirror images
    for k, off in enumerate(offsets):
        i = all_rows[max(0, -off) : min(stored, H - off)]
        r = i + off
        for g in range(nodes_out):
            th = theta_out[i, g]
            lo = np.maximum(edges[r], th - radius_rad)
            hi = np.minimum(edges[r + 1], th + radius_rad)
            ok = hi > lo
            if not ok.any():
                continue
            ii, th, lo, hi = i[ok], th[ok], lo[ok], hi[ok]
            t0 = np.arcsin(np.clip((lo - th) / radius_rad, -1.0, 1.0))
            t1 = np.arcsin(np.clip((hi - th) / radius_rad, -1.0, 1.0))
            for n in range(nodes_in):
                t = 0.5 * (t0 + t1) + 0.5 * (t1 - t0) * xt[n]
                thp = th + radius_rad * np.sin(t)
                # dμ' = sin θ' dθ' = sin θ' ρ cos t dt
                w_in = 0.5 * (t1 - t0) * wt[n] * radius_rad * np.cos(t) * np.sin(thp)
                mi, mr = np.cos(th), np.cos(thp)
                with np.errstate(divide="ignore", invalid="ignore"):
                    c = (cos_rho - mi * mr) / (np.sin(th) * np.sin(thp))
                c = np.where(np.isfinite(c), c, np.where(mi * mr >= cos_rho, -1.0, 1.0))
                h = np.arccos(np.clip(c, -1.0, 1.0)) / a  # half-width in pixels, <= W/2
                keep = (h > 0.0) & (w_in > 0.0)
                rows.append(ii[keep])
                slots.append(np.full(keep.sum(), k))
                halfw.append(h[keep])
                weight.append(wmu[ii[keep], g] * w_in[keep] * a * a)
    flat = np.concatenate(rows) * n_off + np.concatenate(slots)
    order = np.argsort(flat, kind="stable")
    flat, h_all, w_all = flat[order], np.concatenate(halfw)[order], np.concatenate(weight)[order]
    # Each entry's longitude profile in real space: the overlap of a box of half-width h with
    # two unit pixels, Δ ↦ ∫∫ 1[|u − v − Δ| < h] du dv = T(Δ + h) − T(Δ − h), T the CDF of the
    # triangle u − v; zero for |Δ| ≥ h + 1. Summed per row pair on its row of W columns
    # (wrapped: the DFT at ω = 2πm/W is then the DTFT of the unwrapped profile), the real FFT
    # gives the pair's spectrum (real: the profile is even). 2026-12-22: 0.7 s instead of
    # 2.5 s for the DTFT in closed form per entry on the 3× grid, the same kernel to 1e-15.
    spectra = np.zeros((stored * n_off, M))
    reach = np.ceil(h_all).astype(np.int64) + 1
    bounds = np.searchsorted(flat, np.arange(0, stored * n_off + KERNEL_BUILD_PAIRS, KERNEL_BUILD_PAIRS))
    for p0, (e0, e1) in enumerate(zip(bounds[:-1], bounds[1:])):
        if e1 <= e0:
            continue
        base = p0 * KERNEL_BUILD_PAIRS
        n_pairs = min(KERNEL_BUILD_PAIRS, stored * n_off - base)
        count = 2 * reach[e0:e1] + 1
        entry = np.repeat(np.arange(e0, e1), count)
        first = np.cumsum(count) - count
        delta = (np.arange(entry.size) - np.repeat(first, count) - np.repeat(reach[e0:e1], count)).astype(float)
        h = h_all[entry]
        value = w_all[entry] * (_triangle_cdf(delta + h) - _triangle_cdf(delta - h))
        cell = (flat[entry] - base) * W + np.mod(delta, W).astype(np.int64)
        profile = np.bincount(cell, weights=value, minlength=n_pairs * W).reshape(n_pairs, W)
        spectra[base:base + n_pairs] = np.fft.rfft(profile, axis=1).real
    spectra = spectra.reshape(stored, n_off, M)
    _symmetrise(spectra, offsets, H)
    return _finalise(spectra, offsets, omega_row), offsets, omega_row


@lru_cache(maxsize=1)  # 46 MB at 1440x720 for σ = 0.5° (the northern rows, as the disk's)
def _gauss_spectra(H, W, sigma_rad):
    """Row-pair kernel spectra of a spherical Gaussian, point-sampled at pixel centres."""
    edges, mu_edges, omega_row = _row_geometry(H, W)
    theta = 0.5 * (edges[:-1] + edges[1:])
    dtheta = np.pi / H
    kmax = int(np.ceil(GAUSS_CUTOFF_SIGMAS * sigma_rad / dtheta)) + 1
    offsets = tuple(range(-min(kmax, H - 1), min(kmax, H - 1) + 1))
    delta = 2.0 * np.pi * np.arange(W) / W
    hav_delta = np.sin(0.5 * delta) ** 2
    st = np.sin(theta)
    M = W // 2 + 1
    spectra = np.zeros((H, len(offsets), M))
    inv_s2 = 1.0 / (sigma_rad * sigma_rad)
    for k, off in enumerate(offsets):
        lo, hi = max(0, -off), min(H, H - off)
        if hi <= lo or off < 0:
            continue
        ti, tr = theta[lo:hi], theta[lo + off : hi + off]
        hav_dt = np.sin(0.5 * (ti - tr)) ** 2
        # 1 - cos γ = 2 (hav Δθ + sin θ sin θ' hav Δφ), exactly.
        one_minus_cos = 2.0 * (hav_dt[:, None] + (st[lo:hi] * st[lo + off : hi + off])[:, None] * hav_delta[None, :])
        kern = np.exp(-one_minus_cos * inv_s2)
        spec = np.fft.rfft(kern, axis=1).real
        spectra[lo:hi, k] = spec * (omega_row[lo:hi] * omega_row[lo + off : hi + off])[:, None]
    _mirror(spectra, offsets)
    return _finalise(spectra, offsets, omega_row), offsets, omega_row


def clear_kernel_cache():
    """Free the cached disk and Gaussian kernels (they are rebuilt on demand)."""
    _disk_spectra.cache_clear()
    _gauss_spectra.cache_clear()


#: Per-axis variance, in pixels², by which a bilinear (tent) splat read as pixel means spreads a
#: point: the tent's weights about the point, f(1 − f) for a fraction f of a pixel (1/6 on
#: average), plus the pixel's own box (1/12) that a kernel integrating over pixels reads.
SPLAT_BLUR_PX2 = 0.25


def convolve_solar_disk(equirect, disk_diameter_rad, threads=None, bin_factor=1, splat_blur_px2=0.0):
    """Convolve an equirect map with a uniform disk (the sun) on the sphere.

    Parameters
    ----------
    equirect : array_like, shape (H, W) or (H, W, C)
        Pixel means of a density (1/sr), Blender environment mapping.
    disk_diameter_rad : float
        Angular diameter of the disk, radians (≥ 0; 0 returns the map unchanged).
    threads : int or None
        Threads for blocks of rows (None: :func:`runtime.default_threads`; the map is the same
        for any count).
    bin_factor : int
        k > 1: the k × k block means of the result, ``bin_equirect(q, k)`` to rounding, shape
        (H/k, W/k[, C]), computed without the full-size ``q`` (a supersampled render's last
        step: a 4320 × 2160 map with 60 % of its rows lit onto 1440 × 720, two threads, eight
        alternating rounds, 2026-12-25: 0.13 s against 0.24 s convolved, then binned).
    splat_blur_px2 : float
        v > 0: the map was splatted from points and carries their blur, of variance v pixels²
        per axis (:data:`SPLAT_BLUR_PX2` for bilinear splats); it is taken out first, to second
        order, by three taps per axis of variance −v (conservative: ``Σ p Ω`` and constants
        kept exactly), in the same pass as the disk. The disk smooths what the taps leave at
        higher orders; next to a point-like source the result may dip below zero by up to
        v/2 of the disk's edge pixels.

    Returns
    -------
    ndarray, same shape (or binned), float64
        Pixel means of ``q(x) = (1/Ω_disk) ∫_{γ(x, y) < ρ} p(y) dΩ_y`` with ``ρ`` half the
        diameter and ``Ω_disk = 2π(1 − cos ρ)``; ``Σ q Ω = Σ p Ω`` exactly.

    Notes
    -----
    Longitude integrals are exact for piecewise-constant pixels: for latitudes θ, θ' the
    disk covers longitude differences ``|Δφ| < acos((cos ρ − cos θ cos θ')/(sin θ sin θ'))``,
    and the pixel-to-pixel overlap of that box is evaluated in closed form in Fourier space
    (the box convolved with the two pixels' footprints). Latitude integrals use
    :data:`DISK_OUTPUT_NODES` Gauss–Legendre nodes in cos θ per output row and
    :data:`DISK_INPUT_NODES` nodes per input row in the cap-edge variable ``t``
    (``θ' = θ + ρ sin t``, which removes the square-root edge). Against a brute-force
    quadrature the kernel is right to ~1 % per pixel when ρ is one pixel and ~0.3 % when
    ρ is several pixels (random pixel-scale maps, the worst case); the integral is conserved
    exactly either way. A 1440×720×3 map takes ~0.1–0.2 s plus ~0.06 s to build the kernel
    once per (size, diameter) (cached, 3 entries; :func:`clear_kernel_cache`); the 3× grid's
    4320×2160 one 0.3 s per channel, its kernel 0.7 s and 196 MB (2026-12-22, this VM with
    another job on the second core).
    The operator is linear: apply it once to a sum of maps rather than to each term.

        """
    p = _as_map(equirect)
    rho = 0.5 * _check_angle(disk_diameter_rad, "disk_diameter_rad")
    if rho == 0.0:
        return p.copy() if bin_factor == 1 else bin_equirect(p, bin_factor)
    H, W = p.shape[:2]
    v = float(splat_blur_px2)
    if not (np.isfinite(v) and v >= 0.0):
        raise ValueError(f"splat_blur_px2 must be a finite variance >= 0 (pixels²), got {splat_blur_px2!r}")
    spectra, offsets, omega_row = _disk_spectra(H, W, rho)
    return _apply(p, spectra, offsets, omega_row, threads, bin_factor, sharpen=0.5 * v)


def gaussian_blur_sphere(equirect, sigma_rad, threads=None):
    """Blur an equirect map with a spherical Gaussian of standard deviation ``sigma_rad``.

    Parameters
    ----------
    equirect : array_like, shape (H, W) or (H, W, C)
        Pixel means of a density, Blender environment mapping.
    sigma_rad : float
        Standard deviation of the angular distance per axis, radians (≥ 0; 0 = identity).
    threads : int or None
        As in :func:`convolve_solar_disk`.

    Returns
    -------
    ndarray, same shape, float64
        Conserves ``Σ p Ω`` exactly and leaves constants constant.

    Notes
    -----
    The kernel is the von Mises–Fisher ("spherical Gaussian")
    ``k ∝ exp(−(1 − cos γ)/σ²) = exp(−(2 sin(γ/2))²/(2σ²))``: a Gaussian in chord distance,
    equal to the Gaussian in arc distance to 1e-4 for σ ≤ 1°. It is point-sampled at pixel
    centres and cut at :data:`GAUSS_CUTOFF_SIGMAS` σ, so it is accurate for σ of a pixel or
    more; the pixel means add their own box variance (a²/12 per axis).
    """
    p = _as_map(equirect)
    sigma = _check_angle(sigma_rad, "sigma_rad")
    if sigma == 0.0:
        return p.copy()
    H, W = p.shape[:2]
    spectra, offsets, omega_row = _gauss_spectra(H, W, sigma)
    return _apply(p, spectra, offsets, omega_row, threads)


def bin_equirect(equirect, factor):
    """Average an equirect map into ``factor × factor`` blocks, weighted by solid angle.

    Parameters
    ----------
    equirect : array_like, shape (H, W) or (H, W, C)
        ``H`` and ``W`` must be multiples of ``factor``.
    factor : int
        Block size in pixels (≥ 1).

    Returns
    -------
    ndarray, shape (H/factor, W/factor[, C]), float64
        ``Σ p Ω / Σ Ω`` per block: the pixel means of the coarser map, so ``Σ q Ω`` is
        unchanged.
    """
    p = _as_map(equirect)
    f = int(factor)
    if f != factor or f < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    H, W = p.shape[:2]
    if H % f or W % f:
        raise ValueError(f"map size {W}x{H} is not a multiple of factor {f}")
    _, _, omega_row = _row_geometry(H, W)
    om = omega_row[(slice(None),) + (None,) * (p.ndim - 1)]
    weighted = (p * om).reshape((H // f, f, W // f, f) + p.shape[2:]).sum(axis=(1, 3))
    om_block = omega_row.reshape(H // f, f).sum(axis=1) * f
    return weighted / om_block[(slice(None),) + (None,) * (p.ndim - 1)]
