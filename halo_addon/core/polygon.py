"""Batched convex-polygon clipping (Sutherland–Hodgman), vectorised with numpy.

A batch of planar convex polygons is stored padded: ``verts`` (P, M, D) in face coordinates
with ``count`` (P,) valid vertices each; slots past ``count`` repeat vertex 0 so that cyclic
sums such as the area need no mask.
"""

from __future__ import annotations

import numpy as np


def pad_with_first(verts, count):
    """Overwrite the unused slots of every polygon with its first vertex (in place)."""
    m = verts.shape[1]
    unused = np.arange(m)[None, :] >= count[:, None]
    np.copyto(verts, verts[:, :1, :], where=unused[:, :, None])
    return verts


def max_min_last(f):
    """Max and min over a short last axis (a loop over it beats numpy's reduction there)."""
    fmax = f[..., 0].copy()
    fmin = fmax.copy()
    for m in range(1, f.shape[-1]):
        col = f[..., m]
        np.maximum(fmax, col, out=fmax)
        np.minimum(fmin, col, out=fmin)
    return fmax, fmin


def _sutherland_hodgman(verts, count, f):
    """General clip of padded polygons to ``f <= 0`` (f given per vertex): the fallback."""
    p, m, dim = verts.shape
    idx = np.arange(m)[None, :]
    valid = idx < count[:, None]
    nxt = (idx + 1) % count[:, None]
    f_next = np.take_along_axis(f, nxt, axis=1)
    inside = f <= 0.0
    inside_next = f_next <= 0.0
    emit_self = inside & valid
    emit_cross = (inside != inside_next) & valid
    n_emit = emit_self.astype(np.int64) + emit_cross
    new_count = n_emit.sum(axis=1)
    m_out = max(int(new_count.max()), 1)
    start = np.cumsum(n_emit, axis=1) - n_emit
    row_base = (np.arange(p) * m_out)[:, None]
    out = np.empty((p * m_out, dim))
    flat_src = verts.reshape(-1, dim)
    sel = emit_self.ravel()
    out[(start + row_base).ravel()[sel]] = flat_src[sel]
    sel = emit_cross.ravel()
    if sel.any():
        a = flat_src[sel]
        nxt_flat = (nxt + idx * 0 + (np.arange(p) * m)[:, None]).ravel()[sel]
        b = flat_src[nxt_flat]
        fa = f.ravel()[sel]
        fb = f_next.ravel()[sel]
        t = fa / (fa - fb)
        dest = (start + emit_self + row_base).ravel()[sel]
        out[dest] = a + t[:, None] * (b - a)
    out = out.reshape(p, m_out, dim)
    pad_with_first(out, np.maximum(new_count, 1))
    return out, new_count


def clip_below(verts, count, f):
    """Clip padded 2-D (or 3-D) convex polygons to ``f <= 0``, given ``f`` at every slot.

    Parameters
    ----------
    verts : ndarray, shape (P, M, D)
        Padded polygons (slots past ``count`` repeat vertex 0); may be modified in place.
    count : ndarray of int, shape (P,)
        Valid vertices per polygon (0 = empty).
    f : ndarray, shape (P, M)
        A function affine in the vertex position, evaluated at every slot; the kept part is
        ``f <= 0``.

    Returns
    -------
    verts : ndarray, shape (P, M', D)
        Clipped padded polygons (a new array when any polygon changed).
    count : ndarray of int, shape (P,)

    Notes
    -----
    Padding slots repeat vertex 0, so the extremes of ``f`` over all slots are those over the
    valid vertices: polygons wholly inside or outside are settled without clipping, and only
    those that straddle ``f = 0`` go through Sutherland–Hodgman.
    """
    p, m = f.shape
    if p == 0:
        return verts, count
    fmax, fmin = max_min_last(f)
    out_all = fmin > 0.0
    straddle = np.nonzero((fmax > 0.0) & ~out_all & (count > 0))[0]
    if out_all.any():
        count = np.where(out_all, 0, count)
    if straddle.size == 0:
        return verts, count
    sv, sc = _clip_straddling(verts[straddle], count[straddle], f[straddle])
    m_new = sv.shape[1]
    if m_new > m:
        grown = np.empty((p, m_new, verts.shape[2]))
        grown[:, :m] = verts
        grown[:, m:] = verts[:, :1]
        verts = grown
    elif m_new < m:
        sv = pad_to_width(sv, m)
    verts[straddle] = sv
    count = count.copy()
    count[straddle] = sc
    return verts, count


def pad_to_width(verts, width):
    """Padded polygons widened to ``width`` slots, the new slots repeating vertex 0."""
    m = verts.shape[1]
    if m == width:
        return verts
    return np.concatenate([verts, np.repeat(verts[:, :1], width - m, axis=1)], axis=1)


def _clip_straddling(verts, count, f):
    """Sutherland–Hodgman for convex polygons that straddle ``f = 0`` (some ``f <= 0``, some
    ``f > 0``): the kept part is the run of inside vertices between the edge where the boundary
    enters (out → in) and the one where it leaves (in → out), plus the two crossing points.
    The crossing points are computed exactly as :func:`_sutherland_hodgman` does; the result
    starts at the entering crossing point (a cyclic rotation of its output).
    """
    p, m = f.shape
    idx = np.arange(m)[None, :]
    valid = idx < count[:, None]
    nxt = (idx + 1) % count[:, None]
    f_next = np.take_along_axis(f, nxt, axis=1)
    inside = f <= 0.0
    inside_next = f_next <= 0.0
    leaving = inside & ~inside_next & valid
    odd = np.count_nonzero(leaving, axis=1) != 1
    if odd.any():
        # Rounding can make near-duplicate vertices on the line flip sides more than once:
        # those polygons take the general algorithm.
        good = np.nonzero(~odd)[0]
        bad = np.nonzero(odd)[0]
        gv, gc = _clip_straddling(verts[good], count[good], f[good]) if good.size else (verts[:0, :1], count[:0])
        bv, bc = _sutherland_hodgman(verts[bad], count[bad], f[bad])
        width = max(gv.shape[1], bv.shape[1])
        out = np.empty((p, width, verts.shape[2]))
        out[good] = pad_to_width(gv, width)
        out[bad] = pad_to_width(bv, width)
        new_count = np.empty(p, dtype=count.dtype)
        new_count[good] = gc
        new_count[bad] = bc
        return out, new_count
    leave = np.argmax(leaving, axis=1)
    enter = np.argmax(~inside & inside_next & valid, axis=1)
    n_in = (leave - enter) % count
    rows = np.arange(p)

    def crossing(k):
        a = verts[rows, k]
        b = verts[rows, nxt[rows, k]]
        fa = f[rows, k]
        t = fa / (fa - f_next[rows, k])
        return a + t[:, None] * (b - a)

    first = crossing(enter)
    last = crossing(leave)
    width = int(n_in.max()) + 2
    k = np.arange(width)[None, :]
    src = (enter[:, None] + k) % count[:, None]
    out = np.take_along_axis(verts, src[:, :, None], axis=1)
    out[:, 0] = first
    out[rows, n_in + 1] = last
    pad = k > (n_in + 1)[:, None]
    if pad.any():
        out = np.where(pad[:, :, None], first[:, None, :], out)
    return out, n_in + 2


def polygon_area_2d(verts):
    """Signed areas of padded 2-D polygons (P, M, 2), shape (P,), positive counter-clockwise."""
    x, y = verts[..., 0], verts[..., 1]
    xn = np.roll(x, -1, axis=1)
    yn = np.roll(y, -1, axis=1)
    return 0.5 * (x * yn - y * xn).sum(axis=1)
