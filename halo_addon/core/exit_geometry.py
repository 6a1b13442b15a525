"""Exact exit directions of a table's beams anywhere in their cell.

A beam's path fixes its exit direction as a closed-form function of the incident direction
``s`` (towards the light, crystal frame): Snell refraction in at the entry face (normal
``n_e``), mirror reflections at the internal faces, Snell refraction out at the exit face
(normal ``n_x``)::

    t₁ = refract(−s, n_e),   t₂ = g t₁,   e = refract(t₂, n_x),

where ``g`` is the product of the internal reflections. Every prism face lies in one of three
mirror planes of the hexagon and the basal faces in the fourth, so ``g`` is an element of the
crystal's point group D6h (24 elements, :data:`D6H`); an external reflection (a one-face path)
is ``e = −R_{n_e} s``, also an element of D6h applied to ``s``. A table stores, per beam, the
direction and its first derivatives at the cell centre (the paper's intensity ratio to first
order); with ``g`` the renderer evaluates the direction exactly at each sample instead: on the
benchmark scenes at 1° tables the error against 0.25° tables fell from 0.64 / 0.56 / 0.69 % to
0.41 / 0.43 / 0.28 % (S3 / S2 / S4, standard metric, common lattice, every beam evaluated;
notes in the README).

``g`` comes from the path code (base-9 face digits, exact below 20 faces, see
:func:`beams._append_face`); longer paths, whose codes are hashed, get the element that maps
the node's own ``t₁`` to its ``t₂`` (and their derivatives, which settle the elements that fix
a direction on a symmetry plane). Every beam's ``g`` is checked against the stored direction
at its node; a beam that no element reproduces keeps its first-order model (``None`` in
:func:`beam_group_elements`'s mask).
"""

from __future__ import annotations

import math

import numpy as np

from .crystal import N_FACES, HexPrism

#: Base-9 path codes hold the faces exactly below this length (beams.PATH_CODE_MODULUS = 2⁶¹ − 1).
EXACT_CODE_FACES = 19
#: Largest |exact − stored| of a beam's direction at its own node for its element to be
#: accepted: the stored direction is float32 (rounding ≤ 6e-8), the exact one is evaluated in
#: float64; a wrong element is off by at least the angle between two distinct images (> 1e-3
#: except at grazing exits, where the fit's derivative test decides).
NODE_MATCH_TOL = 1e-5


def _d6h():
    mats = []
    for k in range(6):
        c, s = math.cos(k * math.pi / 3.0), math.sin(k * math.pi / 3.0)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        for my in (1.0, -1.0):
            for mz in (1.0, -1.0):
                mats.append(rz @ np.diag([1.0, my, mz]))
    return np.array(mats)


#: The 24 elements of D6h, g = Rz(60°·k)·diag(1, ±1, ±1), index 4k + 2·[y flipped] + [z flipped].
D6H = _d6h()


def _index_of(m):
    d = np.abs(D6H - m[None]).reshape(24, 9).max(axis=1)
    i = int(np.argmin(d))
    if d[i] > 1e-9:
        raise AssertionError("not an element of D6h")
    return i


#: PRODUCT[i, j] = index of D6H[i] @ D6H[j].
PRODUCT = np.array([[_index_of(a @ b) for b in D6H] for a in D6H], dtype=np.int8)


def _face_reflections():
    normals = HexPrism(1.0).normals
    return np.array([_index_of(np.eye(3) - 2.0 * np.outer(n, n)) for n in normals], dtype=np.int8)


#: Index of the mirror reflection in face f's plane, f = 0..7.
FACE_REFLECTION = _face_reflections()
#: Index of −I (the inversion).
INVERSION = _index_of(-np.eye(3))


def decode_internal_faces(codes, lengths):
    """Group element of the internal reflections of paths with exact codes.

    Returns
    -------
    g : ndarray of int8, shape (B,)
        Index into :data:`D6H` of ``R_{f[L−2]} ··· R_{f[1]}`` (identity for two-face paths);
        for one-face paths (external reflections) ``−R_{f[0]}``. Undefined where
        ``lengths > EXACT_CODE_FACES``.
    """
    code = np.asarray(codes, dtype=np.int64).copy()
    length = np.asarray(lengths, dtype=np.int64)
    g = np.zeros(code.size, dtype=np.int8)  # index 0 is the identity
    first = (code % 9) - 1  # the last face (exit, or the only one)
    code //= 9
    single = length == 1
    g[single] = PRODUCT[INVERSION, FACE_REFLECTION[np.clip(first[single], 0, N_FACES - 1)]]
    # Faces f[L−2], f[L−3], ..., f[1] come off the code in that order: g ← g · R_f.
    for depth in range(1, EXACT_CODE_FACES - 1):
        active = length - 1 - depth >= 1  # f[L−1−depth] is internal (index ≥ 1)
        active &= length <= EXACT_CODE_FACES
        if not active.any():
            break
        face = (code[active] % 9) - 1
        g[active] = PRODUCT[g[active], FACE_REFLECTION[np.clip(face, 0, N_FACES - 1)]]
        code //= 9
    return g


def exit_directions(s, g, entry_face, exit_face, length, refractive_index, crystal=None):
    """Exact exit directions, float64 (reference implementation; the renderer's is in float32).

    Parameters
    ----------
    s : ndarray, shape (B, 3)
        Unit directions towards the light, crystal frame.
    g : ndarray of int, shape (B,)
        :data:`D6H` indices (:func:`decode_internal_faces`).
    entry_face, exit_face, length : ndarray of int, shape (B,)
        A path's first and last face and its number of faces.
    refractive_index : float

    Returns
    -------
    e : ndarray, shape (B, 3)
        Exit travel directions (one-face paths: the external reflection).
    valid : ndarray of bool, shape (B,)
        False where the entry face faces away from the light or the exit totally reflects.
    """
    crystal = crystal or HexPrism(1.0)
    n = float(refractive_index)
    ne = crystal.normals[np.asarray(entry_face)]
    nx = crystal.normals[np.asarray(exit_face)]
    gm = D6H[np.asarray(g)]
    single = np.asarray(length) == 1
    c1 = np.einsum("bk,bk->b", ne, s)
    t2 = np.einsum("bij,bj->bi", gm, _refract_in(s, ne, n))
    c2 = np.einsum("bk,bk->b", nx, t2)
    q = 1.0 - n * n * (1.0 - c2 * c2)
    e = n * t2 + (np.sqrt(np.maximum(q, 0.0)) - n * c2)[:, None] * nx
    valid = (c1 > 0.0) & (c2 > 0.0) & (q > 0.0)
    reflected = np.einsum("bij,bj->bi", gm, s)
    e = np.where(single[:, None], reflected, e)
    valid = np.where(single, c1 > 0.0, valid)
    return e, valid


def _refract_in(s, ne, n):
    """Travel directions inside after light from ``s`` (towards it, (B, 3)) enters faces of
    outward normals ``ne`` (B, 3): Snell refraction into ice of index ``n``."""
    c1 = np.einsum("bk,bk->b", ne, s)
    cos1 = np.sqrt(np.maximum(1.0 - (1.0 - c1 * c1) / (n * n), 0.0))
    return -s / n + (c1 / n - cos1)[:, None] * ne


def _fit(table, rows, crystal):
    """Elements of beams ``rows`` from their node's t₁ → t₂ and its derivatives."""
    n = table.spec.refractive_index
    k = table.node[rows]
    n_phi = table.phi_rad.size
    theta = table.theta_rad[k // n_phi]
    phi = table.phi_rad[k % n_phi]
    ne = crystal.normals[table.entry_face[rows]]
    nx = crystal.normals[table.exit_face[rows]]
    e = table.direction[rows].astype(np.float64)
    jac = table.jacobian[rows].astype(np.float64)

    def towards(t, p):
        st = np.sin(t)
        return np.stack([st * np.cos(p), st * np.sin(p), np.cos(t)], axis=-1)

    def inside(sv):
        return _refract_in(sv, ne, n)

    def before_exit(ev):
        ev = ev / np.linalg.norm(ev, axis=1, keepdims=True)
        c = np.einsum("bk,bk->b", nx, ev)
        tang = (ev - c[:, None] * nx) / n  # Snell: inside, the tangential part is the outside one / n
        normal = np.sqrt(np.maximum(1.0 - np.einsum("bk,bk->b", tang, tang), 0.0))
        return tang + normal[:, None] * nx

    h = 1e-4
    t1 = inside(towards(theta, phi))
    t2 = before_exit(e)
    d1 = [(inside(towards(theta + h, phi)) - t1) / h, (inside(towards(theta, phi + h)) - t1) / h]
    d2 = [(before_exit(e + h * jac[:, 0]) - t2) / h, (before_exit(e + h * jac[:, 1]) - t2) / h]
    cost = np.empty((24, rows.size))
    for i, gm in enumerate(D6H):
        c = np.sum((t1 @ gm.T - t2) ** 2, axis=1)
        for a, b in zip(d1, d2):
            c += 1e-4 * np.sum((a @ gm.T - b) ** 2, axis=1)
        cost[i] = c
    return np.argmin(cost, axis=0).astype(np.int8)


def beam_group_elements(table):
    """``(g, exact)`` for every beam of ``table``: :data:`D6H` indices, and where they are known
    to reproduce the beam's direction (elsewhere the renderer keeps the first-order model).

    Paths of up to :data:`EXACT_CODE_FACES` faces are decoded once per distinct path (the
    decoding is exact: ``tests/test_exit_geometry.py`` checks every beam of whole tables
    against the stored directions); longer ones are fitted at their node and checked there.
    """
    crystal = HexPrism(table.spec.aspect)
    length = table.length.astype(np.int64)
    codes = np.asarray(table.path_codes, dtype=np.int64)
    digits = np.zeros(codes.size, dtype=np.int64)
    c = codes.copy()
    while np.any(c > 0):
        digits += c > 0
        c //= 9
    g = decode_internal_faces(codes, np.minimum(digits, EXACT_CODE_FACES + 1))[table.path_id]
    exact = length <= EXACT_CODE_FACES
    rows = np.flatnonzero(~exact)
    if rows.size:
        g[rows] = _fit(table, rows, crystal)
        e, _ = exit_directions(table.node_directions()[table.node[rows]], g[rows], table.entry_face[rows],
                               table.exit_face[rows], length[rows], table.spec.refractive_index, crystal)
        exact[rows] = np.abs(e - table.direction[rows]).max(axis=1) <= NODE_MATCH_TOL
    return g, exact
