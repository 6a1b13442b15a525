"""Batched convex-polygon clipping (Sutherland–Hodgman), vectorised with numpy.

A batch of P planar convex polygons is stored vertex-major and padded: coordinates ``x, y``
of shape (M, P), slot k of polygon i at ``[k, i]``, with ``count`` (P,) valid vertices each;
slots past ``count`` repeat vertex 0, so that cyclic sums such as the area and extremes over
all slots need no mask. Vertex-major rows are contiguous: every per-vertex step is one numpy
operation over all polygons, and reductions over the few vertices are elementwise over rows.
"""

from __future__ import annotations

import numpy as np


def max_min_rows(f):
    """Max and min over the first (vertex) axis of ``f`` (M, P), each shape (P,)."""
    return f.max(axis=0), f.min(axis=0)


def pad_rows(a, width):
    """Vertex-major padded polygons ``a`` (M, P) widened to ``width`` slots (new slots repeat
    vertex 0); ``a`` itself when it is wide enough."""
    m = a.shape[0]
    if m >= width:
        return a
    out = np.empty((width,) + a.shape[1:])
    out[:m] = a
    out[m:] = a[0]
    return out


def _sutherland_hodgman(x, y, count, f):
    """General clip of padded polygons to ``f <= 0`` (``f`` given per slot): the fallback for
    polygons whose vertices on the line make it cross more than twice after rounding."""
    m, p = f.shape
    slot = np.arange(m)[:, None]
    valid = slot < count[None, :]
    nxt = np.where(slot + 1 < count[None, :], slot + 1, 0)
    cols = np.arange(p)[None, :]
    f_next = f[nxt, cols]
    inside = f <= 0.0
    emit_self = inside & valid
    emit_cross = (inside != (f_next <= 0.0)) & valid
    n_emit = emit_self.astype(np.int64) + emit_cross
    new_count = n_emit.sum(axis=0)
    m_out = max(int(new_count.max()), 1)
    start = np.cumsum(n_emit, axis=0) - n_emit
    ox = np.empty((m_out, p))
    oy = np.empty((m_out, p))
    rows, cc = np.nonzero(emit_self)
    ox[start[rows, cc], cc] = x[rows, cc]
    oy[start[rows, cc], cc] = y[rows, cc]
    rows, cc = np.nonzero(emit_cross)
    if rows.size:
        nr = nxt[rows, cc]
        fa = f[rows, cc]
        t = fa / (fa - f_next[rows, cc])
        dest = start[rows, cc] + emit_self[rows, cc]
        ox[dest, cc] = x[rows, cc] + t * (x[nr, cc] - x[rows, cc])
        oy[dest, cc] = y[rows, cc] + t * (y[nr, cc] - y[rows, cc])
    unused = np.arange(m_out)[:, None] >= np.maximum(new_count, 1)[None, :]
    np.copyto(ox, ox[:1], where=unused)
    np.copyto(oy, oy[:1], where=unused)
    return ox, oy, new_count


#: Widest padded polygon whose inside/outside pattern :func:`_transitions` looks up in a table
#: (one bit per slot); wider ones take ``np.nonzero``.
_TRANSITION_BITS = 12


def _transition_tables(bits):
    """For every pattern of ``bits`` inside flags (bit k = slot k inside), cyclically: the slot
    where the boundary leaves (inside, next outside) and where it enters (outside, next inside),
    -1 unless there is exactly one of each."""
    pattern = np.arange(1 << bits)
    slot = np.arange(bits)[:, None]
    inside = (pattern >> slot) & 1 == 1
    in_next = np.roll(inside, -1, axis=0)
    leave_at = inside & ~in_next
    enter_at = in_next & ~inside
    single = (leave_at.sum(axis=0) == 1) & (enter_at.sum(axis=0) == 1)
    leave = np.where(single, leave_at.argmax(axis=0), -1).astype(np.int8)
    enter = np.where(single, enter_at.argmax(axis=0), -1).astype(np.int8)
    return leave, enter


#: ``_TRANSITIONS[m]``: the tables of :func:`_transition_tables` for m slots.
_TRANSITIONS = (None,) + tuple(_transition_tables(m) for m in range(1, _TRANSITION_BITS + 1))
#: Bit k of a slot pattern, as a column to weight the slots' flags with.
_SLOT_BITS = (1 << np.arange(_TRANSITION_BITS, dtype=np.int16))[:, None]


def _run_slot_table(bits):
    """Source slot of each output slot of :func:`_clip_straddling` (rows: output slots 0 to
    ``bits + 1``), per key ``count << 8 | enter << 4 | n_in`` (columns): output slot k < n_in
    takes input slot ``(enter + 1 + k) mod count``, the others ``(enter + 1) mod count``."""
    key = np.arange((bits + 1) << 8)
    count, enter, n_in = key >> 8, (key >> 4) & 15, key & 15
    k = np.arange(bits + 2)[:, None]
    src = k * (k < n_in) + enter + 1
    src -= count * (src >= count)
    return src.astype(np.intp)


#: :func:`_run_slot_table` for polygons of up to ``_TRANSITION_BITS`` slots.
_RUN_SLOTS = _run_slot_table(_TRANSITION_BITS)


def _pattern(inside):
    """Inside flags ``inside`` (M, S) as one integer per column (bit k = slot k), for M up to
    ``_TRANSITION_BITS``."""
    return (inside * _SLOT_BITS[:inside.shape[0]]).sum(axis=0, dtype=np.int16)


def _coded_transitions(code, m):
    """:func:`_transitions` of columns of ``m`` slots given by their :func:`_pattern` codes."""
    leave, enter = _TRANSITIONS[m]
    return leave.take(code).astype(np.intp), enter.take(code).astype(np.intp)


def _transitions(inside):
    """Leaving and entering slots of each column of ``inside`` (M, S) (see
    :func:`_transition_tables`), -1 where a column does not cross exactly twice."""
    m = inside.shape[0]
    if m > _TRANSITION_BITS:
        in_next = np.empty_like(inside)
        in_next[:-1] = inside[1:]
        in_next[-1] = inside[0]
        s = inside.shape[1]
        lk, lc = np.nonzero(inside & ~in_next)
        ek, ec = np.nonzero(in_next & ~inside)
        leave = np.full(s, -1)
        enter = np.full(s, -1)
        leave[lc] = lk
        enter[ec] = ek
        odd = (np.bincount(lc, minlength=s) != 1) | (np.bincount(ec, minlength=s) != 1)
        leave[odd] = -1
        enter[odd] = -1
        return leave, enter
    return _coded_transitions(_pattern(inside), m)


def _clip_straddling(x, y, cols, count, f, min_width=0, at=None, crossings=None):
    """Sutherland–Hodgman for convex polygons that straddle ``f = 0`` (some ``f <= 0``, some
    ``f > 0``): the kept part is the run of inside vertices between the edge where the boundary
    enters (out → in) and the one where it leaves (in → out), plus the two crossing points (a
    cyclic rotation of Sutherland–Hodgman's output).

    ``x, y`` (M, P) are the whole batch; the polygons clipped are its columns ``cols`` (S,),
    with ``count`` (S,) vertices and ``f`` at their slots: columns ``at`` (S,) of ``f`` (M, F)
    (default: all, F = S). ``crossings``: their leaving and entering slots
    (:func:`_transitions`), if known. Returns the clipped polygons ``ox, oy`` (M', S),
    ``M' >= min_width`` slots (padded), and their counts (S,).

    Padding slots repeat vertex 0, so slot k's successor is slot k + 1 (slot 0 after the last
    slot) for every valid vertex, and padding slots never cross: no mask and no modulus.
    """
    m, n_f = f.shape
    s = cols.size
    p = x.shape[1]
    if at is None:
        at = np.arange(s)
    leave, enter = _transitions(f.take(at, axis=1) <= 0.0) if crossings is None else crossings
    if leave.min() < 0:
        # Rounding can make near-duplicate vertices on the line flip sides more than once:
        # those polygons take the general algorithm.
        odd = leave < 0
        good = np.nonzero(~odd)[0]
        bad = np.nonzero(odd)[0]
        parts = []
        if good.size:
            parts.append((good,) + _clip_straddling(x, y, cols[good], count[good], f, min_width, at[good],
                                                    (leave[good], enter[good])))
        bc = cols[bad]
        parts.append((bad,) + _sutherland_hodgman(x.take(bc, axis=1), y.take(bc, axis=1), count[bad],
                                                  f.take(at[bad], axis=1)))
        width = max(max(q[1].shape[0] for q in parts), min_width)
        ox = np.empty((width, s))
        oy = np.empty((width, s))
        new_count = np.empty(s, dtype=count.dtype)
        for sub, px, py, pc in parts:
            ox[:, sub] = pad_rows(px, width)
            oy[:, sub] = pad_rows(py, width)
            new_count[sub] = pc
        return ox, oy, new_count
    # Index arithmetic on comparisons rather than np.where / masked assignment, whose loops
    # mispredict branches on random conditions.
    n_in = leave - enter
    n_in += count * (n_in < 0)
    xf, yf, ff = x.ravel(), y.ravel(), f.ravel()
    local = np.arange(s)
    # The crossing points on the entering edge (first s) and the leaving edge (last s), in
    # one pass: edge k → k + 1 at t = f_k / (f_k − f_{k+1}).
    k = np.concatenate([enter, leave])
    k1 = k + 1
    k1 *= k1 != m
    at2 = np.concatenate([at, at])
    cols2 = np.concatenate([cols, cols])
    fa = ff.take(k * n_f + at2)
    t = fa / (fa - ff.take(k1 * n_f + at2))
    a = k * p + cols2
    b = k1 * p + cols2
    xa = xf.take(a)
    ya = yf.take(a)
    cross_x = xa + t * (xf.take(b) - xa)
    cross_y = ya + t * (yf.take(b) - ya)
    fx, lx = cross_x[:s], cross_x[s:]
    fy, ly = cross_y[:s], cross_y[s:]
    # Output: the inside run from vertex enter + 1, then the leaving and entering crossing
    # points; padding slots repeat the first inside vertex, so one take fills them too.
    # Padding slots past n_in + 2 take the first inside vertex, output vertex 0.
    width = max(int(n_in.max()) + 2, min_width)
    if m <= _TRANSITION_BITS:
        key = count << 8
        key |= enter << 4
        key |= n_in
        src = _RUN_SLOTS[:width].take(key, axis=1)
    else:
        k = np.arange(width)[:, None]
        src = k * (k < n_in)
        src += enter + 1
        src -= count * (src >= count)
    src *= p
    src += cols
    ox = xf.take(src)
    oy = yf.take(src)
    put = n_in * s + local
    oxf, oyf = ox.ravel(), oy.ravel()
    oxf[put] = lx
    oyf[put] = ly
    put += s
    oxf[put] = fx
    oyf[put] = fy
    return ox, oy, n_in + 2


def clip_columns(x, y, count, cols, f):
    """Clip some of a batch of padded convex polygons to ``f <= 0``, given ``f`` at their slots.

    Parameters
    ----------
    x, y : ndarray, shape (M, P)
        Vertex-major padded polygons (slots past ``count`` repeat vertex 0); updated in place
        unless they must grow.
    count : ndarray of int, shape (P,)
        Valid vertices per polygon (0 = empty); updated in place.
    cols : ndarray of int, shape (S,)
        The polygons to clip.
    f : ndarray, shape (M, S)
        A function affine in the vertex position, evaluated at every slot of those polygons;
        the kept part is ``f <= 0``.

    Returns
    -------
    x, y : ndarray, shape (M', P)
        The batch with those polygons clipped, ``M' >= M`` (the inputs, updated, unless a
        clipped polygon needs more slots).

    Notes
    -----
    Padding slots repeat vertex 0, so the signs of ``f`` over all slots are those over the
    valid vertices: polygons wholly inside or outside (read off the slots' inside pattern, which
    the clip needs anyway) are settled without clipping, and only those that straddle ``f = 0``
    go through Sutherland–Hodgman.
    """
    if cols.size == 0:
        return x, y
    m, p = x.shape
    cnt = count.take(cols)
    crossings = None
    if m <= _TRANSITION_BITS:
        # One pattern code per polygon settles those wholly outside (no slot inside) and
        # wholly inside (every slot) and gives the straddling ones' crossings.
        code = _pattern(f <= 0.0)
        out_all = code == 0
        straddle = code != (1 << m) - 1
    else:
        fmax, fmin = max_min_rows(f)
        out_all = fmin > 0.0
        straddle = fmax > 0.0
    if out_all.any():
        count[cols[out_all]] = 0
    straddle &= ~out_all
    straddle &= cnt > 0
    at = None
    if not straddle.all():
        at = np.nonzero(straddle)[0]
        if at.size == 0:
            return x, y
        cols, cnt = cols.take(at), cnt.take(at)
    if m <= _TRANSITION_BITS:
        crossings = _coded_transitions(code if at is None else code.take(at), m)
    ox, oy, oc = _clip_straddling(x, y, cols, cnt, f, m, at, crossings)
    width = ox.shape[0]
    if width > m:
        x, y, m = pad_rows(x, width), pad_rows(y, width), width
    x[:, cols] = ox
    y[:, cols] = oy
    count[cols] = oc
    return x, y


def polygon_area_2d(x, y):
    """Signed areas of vertex-major padded polygons ``x, y`` (M, P), shape (P,), positive
    counter-clockwise (shoelace; the padding repeats vertex 0 and adds nothing)."""
    acc = x[-1] * y[0] - y[-1] * x[0]
    for k in range(x.shape[0] - 1):
        acc += x[k] * y[k + 1]
        acc -= y[k] * x[k + 1]
    return 0.5 * acc
