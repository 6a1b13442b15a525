"""Image projections: pixel directions, exact pixel solid angles, splatting and resampling.

Three projections share one interface (BRIEF "Projections"):

- :class:`EquirectProjection` — the full sphere in Blender's environment mapping
  (DESIGN §1, :mod:`.conventions`);
- :class:`PinholeProjection` — a perspective camera (the paper's set-up);
- :class:`FisheyeProjection` — a zenith-centred equal-area (equisolid) all-sky dome.

Pixel coordinates are continuous: pixel ``(r, c)`` covers column ``x`` in ``[c, c + 1)``
and row ``y`` in ``[r, r + 1)``; row 0 is the top of the image. A splatted map is a density
in 1/sr: each pixel holds the weight that landed in it divided by its solid angle, so
``sum(map * solid_angles()) == sum(weights)`` (to rounding) for every weight whose direction
lands in a valid pixel.
"""

from __future__ import annotations

import numpy as np

from .conventions import equirect_row_solid_angle, equirect_uv, unit_vector

SPLAT_MODES = ("bilinear", "nearest")
#: Points per splatting chunk (bounds temporary memory at ~100 MB).
SPLAT_CHUNK = 1 << 20


def _check_size(width, height):
    w, h = int(width), int(height)
    if w != width or h != height or w < 1 or h < 1:
        raise ValueError(f"width and height must be positive integers, got {width!r} x {height!r}")
    return w, h


def _as_directions(d):
    d = np.asarray(d, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (N, 3), got {d.shape}")
    return d


def _as_weights(weight, n):
    w = np.asarray(weight, dtype=float)
    if w.ndim == 0:
        w = np.full(n, float(w))
    if w.shape[0] != n or w.ndim > 2:
        raise ValueError(f"weight must have shape (N,) or (N, C) with N = {n}, got {w.shape}")
    return w


class _Projection:
    """Shared splatting and resampling; subclasses define the geometry.

    Subclasses implement ``to_pixel``, ``pixel_to_direction`` (returning the direction and
    the solid angle per unit pixel area at continuous pixel coordinates) and
    ``solid_angles``; ``_fold`` says what happens to bilinear weight that spills past the
    image border.
    """

    width: int
    height: int

    # -- geometry (subclasses) ---------------------------------------------------------
    def to_pixel(self, d):  # pragma: no cover - abstract
        raise NotImplementedError

    def pixel_to_direction(self, x, y):  # pragma: no cover - abstract
        raise NotImplementedError

    def solid_angles(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def median_solid_angle(self):
        """Median pixel solid angle, sr (the scale of a pixel)."""
        return float(np.median(self.solid_angles()))

    def solid_angles_broadcast(self):
        """:meth:`solid_angles` or a smaller array that broadcasts to it (H, W)."""
        return self.solid_angles()

    def pixel_directions(self):
        """Unit viewing directions at the pixel centres, world frame, shape (H, W, 3)."""
        x = np.arange(self.width) + 0.5
        y = np.arange(self.height) + 0.5
        d, _ = self.pixel_to_direction(x[None, :], y[:, None])
        return d

    # -- splatting ---------------------------------------------------------------------
    def splat(self, d, weight, mode="bilinear"):
        """Accumulate weights at directions into a density map.

        Parameters
        ----------
        d : array_like, shape (N, 3)
            Unit viewing directions, world frame.
        weight : array_like, shape (N,) or (N, C), or a scalar
            Weights (power fractions) carried by the directions.
        mode : {"bilinear", "nearest"}
            ``"nearest"`` bins each weight into the pixel containing it; ``"bilinear"``
            spreads it over the four nearest pixel centres with tent (bilinear) weights.

        Returns
        -------
        ndarray, shape (H, W) or (H, W, C), float64
            Weight per pixel divided by the pixel's solid angle: a mean density in 1/sr.
            ``sum(map * solid_angles())`` equals the summed weight of the directions that
            land in valid pixels (``to_pixel`` valid); other directions are dropped.

        Notes
        -----
        Bilinear weight spilling past the image edge is folded back onto the edge pixel
        (equirect: wrapped in longitude, clamped at the poles), so no valid weight is lost.
        Accumulation is ``np.bincount`` on flat indices in float64.
        """
        if mode not in SPLAT_MODES:
            raise ValueError(f"mode must be one of {SPLAT_MODES}, got {mode!r}")
        d = _as_directions(d)
        w = _as_weights(weight, d.shape[0])
        acc = self._new_accumulator(mode, w.shape[1:])
        # Chunks keep the temporaries small (and reused by the allocator) for any N.
        for s in range(0, d.shape[0], SPLAT_CHUNK):
            x, y, valid = self.to_pixel(d[s : s + SPLAT_CHUNK])
            ws = w[s : s + SPLAT_CHUNK]
            if not np.all(valid):
                x, y, ws = x[valid], y[valid], ws[valid]
            if mode == "nearest":
                self._add_nearest(acc, x, y, ws)
            else:
                self._add_bilinear(acc, x, y, ws)
        acc = self._finish(acc, mode)
        omega = self.solid_angles()
        if acc.ndim == 3:
            omega = omega[..., None]
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(omega > 0.0, acc / np.where(omega > 0.0, omega, 1.0), 0.0)
        return out

    def _new_accumulator(self, mode, channels):
        W, H = self.width, self.height
        if mode == "nearest":
            return np.zeros((H * W,) + channels)
        # Bilinear: pixel rows -1..H and columns -1..W; the border is folded in _finish.
        return np.zeros((H + 2, W + 2) + channels)

    def _finish(self, acc, mode):
        if mode == "nearest":
            return acc.reshape((self.height, self.width) + acc.shape[1:])
        return self._fold(acc)

    def _add_nearest(self, acc, x, y, w):
        W, H = self.width, self.height
        flat = np.clip(y.astype(np.intp), 0, H - 1)
        flat *= W
        flat += np.clip(x.astype(np.intp), 0, W - 1)
        acc += self._bincount(flat, w, H * W)

    def _add_bilinear(self, q, x, y, w):
        """Tent splat: four bincounts on the dual grid of pixel-centre cells."""
        W, H = self.width, self.height
        # Valid coordinates are >= 0, so truncation is floor: cp = floor(x - 0.5) + 1 is the
        # dual-cell column over columns -1..W-1 of the (H+1) x (W+1) grid of centre cells.
        tx = x + 0.5
        cp = tx.astype(np.intp)
        tx -= cp
        ty = y + 0.5
        flat = ty.astype(np.intp)
        ty -= flat
        flat *= W + 1
        flat += cp
        del cp
        if w.ndim == 2:
            tx, ty = tx[:, None], ty[:, None]
        w_bottom = w * ty  # weight going to row r0 + 1
        w_top = w - w_bottom  # >= 0: rounding of w*ty never exceeds w for ty in [0, 1)
        n = (H + 1) * (W + 1)
        shape = (H + 1, W + 1) + w.shape[1:]
        right = np.empty_like(w_top)
        for wr, dr in ((w_top, 0), (w_bottom, 1)):
            np.multiply(wr, tx, out=right)
            q[dr : dr + H + 1, 1 : W + 2] += self._bincount(flat, right, n).reshape(shape)
            left = np.subtract(wr, right, out=wr)
            q[dr : dr + H + 1, 0 : W + 1] += self._bincount(flat, left, n).reshape(shape)

    @staticmethod
    def _bincount(flat, w, n):
        if w.ndim == 1:
            return np.bincount(flat, weights=w, minlength=n)
        return np.stack([np.bincount(flat, weights=w[:, k], minlength=n) for k in range(w.shape[1])], axis=-1)

    def _fold(self, q):
        """Clamp: border rows/columns of the padded grid go to the edge pixels."""
        q[1] += q[0]
        q[-2] += q[-1]
        q[:, 1] += q[:, 0]
        q[:, -2] += q[:, -1]
        return q[1:-1, 1:-1].copy()

    # -- resampling --------------------------------------------------------------------
    def resample(self, equirect_map, supersample=3):
        """Render an equirect map into this projection, area-averaging each pixel.

        Parameters
        ----------
        equirect_map : array_like, shape (He, We) or (He, We, C)
            Map in Blender's environment mapping (row 0 = zenith), any resolution.
        supersample : int
            ``k``: each pixel averages ``k × k`` sub-samples at the centres of a regular
            sub-grid, weighted by the solid angle each sub-sample stands for.

        Returns
        -------
        ndarray, shape (H, W) or (H, W, C), float64
            Solid-angle-weighted mean of the bilinearly interpolated map over each pixel
            (longitude wraps, latitude clamps at the poles); 0 in invalid pixels.
        """
        k = int(supersample)
        if k < 1 or k != supersample:
            raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
        src = np.asarray(equirect_map, dtype=float)
        if src.ndim not in (2, 3):
            raise ValueError(f"equirect_map must have shape (H, W) or (H, W, C), got {src.shape}")
        W, H = self.width, self.height
        acc = np.zeros((H, W) + src.shape[2:])
        wsum = np.zeros((H, W))
        xs = np.arange(W)[None, :]
        ys = np.arange(H)[:, None]
        for i in range(k):
            for j in range(k):
                d, jac = self.pixel_to_direction(xs + (j + 0.5) / k, ys + (i + 0.5) / k)
                val = equirect_lookup(src, d)
                if val.ndim == 3:
                    acc += val * jac[..., None]
                else:
                    acc += val * jac
                wsum += jac
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(wsum > 0.0, 1.0 / np.where(wsum > 0.0, wsum, 1.0), 0.0)
        out = acc * (scale[..., None] if acc.ndim == 3 else scale)
        # Rim pixels of the fisheye can have solid angle but no sub-sample inside the
        # circle: give them the value at their centre moved onto the horizon.
        missed = (wsum == 0.0) & (self.solid_angles() > 0.0)
        if np.any(missed):
            d = self.pixel_directions()[missed]
            d[:, 2] = np.maximum(d[:, 2], 0.0)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            out[missed] = equirect_lookup(src, d)
        return out


def equirect_lookup(equirect_map, d):
    """Bilinear lookup of an equirect map at directions (longitude wraps, poles clamp).

    Parameters
    ----------
    equirect_map : ndarray, shape (He, We) or (He, We, C)
        Values at pixel centres, Blender environment mapping.
    d : ndarray, shape (..., 3)
        Unit directions.

    Returns
    -------
    ndarray, shape (...) or (..., C)
    """
    src = np.asarray(equirect_map, dtype=float)
    He, We = src.shape[:2]
    u, v = equirect_uv(d)
    fx = u * We - 0.5
    fy = v * He - 0.5
    c0 = np.floor(fx)
    r0 = np.floor(fy)
    tx = fx - c0
    ty = fy - r0
    c0 = c0.astype(np.intp) % We
    c1 = (c0 + 1) % We
    r1 = np.clip(r0.astype(np.intp) + 1, 0, He - 1)
    r0 = np.clip(r0.astype(np.intp), 0, He - 1)
    if src.ndim == 3:
        tx, ty = tx[..., None], ty[..., None]
    top = src[r0, c0] * (1.0 - tx) + src[r0, c1] * tx
    bottom = src[r1, c0] * (1.0 - tx) + src[r1, c1] * tx
    return top * (1.0 - ty) + bottom * ty


class EquirectProjection(_Projection):
    """Full-sphere equirect map in Blender's environment mapping.

    Column ``x = u·W`` with ``u = 0.5 − atan2(d_y, d_x)/2π`` (+X at the image centre), row
    ``y = v·H`` with ``v = acos(d_z)/π`` (row 0 = zenith), as in :mod:`.conventions`.

    Parameters
    ----------
    width, height : int
        Map size in pixels (usually ``width = 2·height``).
    """

    def __init__(self, width, height):
        self.width, self.height = _check_size(width, height)

    def __repr__(self):
        return f"EquirectProjection({self.width}, {self.height})"

    def to_pixel(self, d):
        """Continuous pixel coordinates of unit directions.

        Parameters
        ----------
        d : array_like, shape (N, 3)

        Returns
        -------
        x, y : ndarray, shape (N,)
            Column in [0, W), row in [0, H].
        valid : ndarray of bool, shape (N,)
            False only for non-finite directions.
        """
        d = _as_directions(d)
        W = self.width
        x = np.arctan2(d[:, 1], d[:, 0])
        x *= -W / (2.0 * np.pi)
        x += 0.5 * W
        # atan2 lies in [-π, π], so x is in [0, W]; x = W is the seam itself (x = 0).
        np.minimum(x, np.nextafter(float(W), 0.0), out=x)
        y = np.clip(d[:, 2], -1.0, 1.0)
        np.arccos(y, out=y)
        y *= self.height / np.pi
        valid = np.isfinite(x + y)
        return x, y, valid

    def component_pixels(self, dx, dy, dz):
        """:meth:`to_pixel` of directions given as three 1-D component arrays, in their dtype.

        The splat's fast path: float32 components stay float32 (their own rounding, ~1e-7
        rad, is far below a pixel), and no (N, 3) copy is made.

        Returns
        -------
        x, y : ndarray, shape (N,)
            As :meth:`to_pixel` (column in [0, W), row in [0, H]).
        valid : ndarray of bool or None
            None when every direction is finite (the common case, found from two sums).
        """
        dt = np.result_type(dx, dy, dz, np.float32)
        W = self.width
        x = np.arctan2(dy, dx, dtype=dt)
        x *= dt.type(-W / (2.0 * np.pi))
        x += dt.type(0.5 * W)
        np.minimum(x, np.nextafter(dt.type(W), dt.type(0.0)), out=x)
        y = np.clip(dz, -1.0, 1.0).astype(dt, copy=False)
        np.arccos(y, out=y)
        y *= dt.type(self.height / np.pi)
        valid = None if np.isfinite(x.sum() + y.sum()) else np.isfinite(x + y)
        return x, y, valid

    def pixel_to_direction(self, x, y):
        """Direction at continuous pixel coordinates and the solid angle per unit pixel area.

        Returns
        -------
        d : ndarray, shape (..., 3)
        jacobian : ndarray, shape (...)
            ``dΩ / (dx dy) = (2π/W)(π/H) sin θ``, sr per pixel area.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        lon = np.pi - x * (2.0 * np.pi / self.width)
        polar = np.clip(y, 0.0, self.height) * (np.pi / self.height)
        s = np.sin(polar)
        d = np.stack([s * np.cos(lon), s * np.sin(lon), np.cos(polar)], axis=-1)
        jac = (2.0 * np.pi / self.width) * (np.pi / self.height) * s
        return d, jac

    def solid_angles(self):
        """Exact pixel solid angles, shape (H, W), sr; they sum to 4π."""
        row = equirect_row_solid_angle(self.width, self.height)
        return np.repeat(row[:, None], self.width, axis=1)

    def median_solid_angle(self):
        """Median pixel solid angle, sr: the rows' median, every row holding W pixels of one
        solid angle (S6's 3× grid: 0.26 s for the median of 9.3 M pixels)."""
        return float(np.median(equirect_row_solid_angle(self.width, self.height)))

    def solid_angles_broadcast(self):
        """The rows' solid angles, (H, 1) (a full (H, W) map of them is 75 MB on S6's 3× grid)."""
        return equirect_row_solid_angle(self.width, self.height)[:, None]

    def _fold(self, q):
        """Wrap columns in longitude; clamp rows at the poles."""
        # Padded column j holds image column j - 1: column -1 -> W - 1, column W -> 0.
        q[:, -2] += q[:, 0]
        q[:, 1] += q[:, -1]
        q[1] += q[0]
        q[-2] += q[-1]
        return q[1:-1, 1:-1].copy()


class PinholeProjection(_Projection):
    """Perspective (pinhole) camera.

    Parameters
    ----------
    look_dir : array_like, shape (3,)
        Viewing direction of the image centre, world frame.
    up : array_like, shape (3,)
        World vector that appears upwards in the image (need not be orthogonal to
        ``look_dir``, must not be parallel to it).
    fov_rad : float
        Horizontal field of view, radians, in (0, π).
    width, height : int
        Image size; pixels are square on the image plane.

    Notes
    -----
    Image plane at unit distance with pixel pitch ``p = 2 tan(fov/2) / W``; the image x axis
    is ``right = look × up`` (normalised), rows run top-down. The solid angle of a pixel is
    exact: with ``G(a, b) = atan(a b / sqrt(1 + a² + b²))`` the rectangle
    ``[a0, a1] × [b0, b1]`` on the plane subtends ``G(a1,b1) − G(a0,b1) − G(a1,b0) + G(a0,b0)``.
    """

    def __init__(self, look_dir, up, fov_rad, width, height):
        self.width, self.height = _check_size(width, height)
        fov = float(fov_rad)
        if not (0.0 < fov < np.pi):
            raise ValueError(f"fov_rad must be in (0, pi), got {fov_rad!r}")
        self.fov_rad = fov
        self.forward = unit_vector(look_dir, "look_dir")
        up = unit_vector(up, "up")
        right = np.cross(self.forward, up)
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("up must not be parallel to look_dir")
        self.right = right / np.linalg.norm(right)
        self.up = np.cross(self.right, self.forward)
        self.pitch = 2.0 * np.tan(0.5 * fov) / self.width

    def __repr__(self):
        return (
            f"PinholeProjection(look_dir={self.forward.tolist()}, up={self.up.tolist()}, "
            f"fov_rad={self.fov_rad!r}, width={self.width}, height={self.height})"
        )

    def _plane(self, x, y):
        return (x - 0.5 * self.width) * self.pitch, (0.5 * self.height - y) * self.pitch

    def to_pixel(self, d):
        """Continuous pixel coordinates; valid for directions in front that hit the image."""
        d = _as_directions(d)
        f = d @ self.forward
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (f * self.pitch)
            x = (d @ self.right) * inv + 0.5 * self.width
            y = 0.5 * self.height - (d @ self.up) * inv
        valid = (f > 0.0) & (x >= 0.0) & (x < self.width) & (y >= 0.0) & (y < self.height)
        return x, y, valid

    def component_pixels(self, dx, dy, dz):
        """:meth:`to_pixel` of directions given as three 1-D component arrays (float64)."""
        return self.to_pixel(np.stack([dx, dy, dz], axis=-1))

    def pixel_to_direction(self, x, y):
        """Direction at continuous pixel coordinates and ``dΩ/(dx dy)`` (sr per pixel area)."""
        a, b = self._plane(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        a, b = np.broadcast_arrays(a, b)
        r2 = 1.0 + a * a + b * b
        inv = 1.0 / np.sqrt(r2)
        d = (self.forward + a[..., None] * self.right + b[..., None] * self.up) * inv[..., None]
        jac = self.pitch**2 * inv**3
        return d, jac

    def solid_angles(self):
        """Exact pixel solid angles, shape (H, W), sr."""
        a = (np.arange(self.width + 1) - 0.5 * self.width) * self.pitch
        b = (0.5 * self.height - np.arange(self.height + 1)) * self.pitch
        A, B = np.meshgrid(a, b)
        G = np.arctan(A * B / np.sqrt(1.0 + A * A + B * B))
        # Rows run top-down (b decreasing), so the row difference flips sign.
        return -(G[1:, 1:] - G[1:, :-1] - G[:-1, 1:] + G[:-1, :-1])


def _disk_quadrant_area(x, y, radius):
    """Area of ``[0, x] × [0, y] ∩ {u² + v² ≤ R²}`` with signs (odd in x and in y)."""
    sx, sy = np.sign(x), np.sign(y)
    x = np.minimum(np.abs(x), radius)
    y = np.minimum(np.abs(y), radius)
    R2 = radius * radius
    ustar = np.sqrt(np.maximum(R2 - y * y, 0.0))  # where the circle crosses height y

    def g(u):  # integral of sqrt(R² - t²) from 0 to u
        return 0.5 * (u * np.sqrt(np.maximum(R2 - u * u, 0.0)) + R2 * np.arcsin(np.clip(u / radius, -1.0, 1.0)))

    inside = y * np.minimum(x, ustar)
    arc = np.where(x > ustar, g(x) - g(ustar), 0.0)
    return sx * sy * (inside + arc)


class FisheyeProjection(_Projection):
    """Zenith-centred equisolid (equal-area) all-sky dome of the upper hemisphere.

    The sky as seen from below, looking up (an all-sky camera): the zenith at the image
    centre, the horizon on the inscribed circle of radius ``R = min(W, H)/2`` pixels, zenith
    angle θ at radius ``ρ = R·√2·sin(θ/2)``. The world azimuth ``up_azimuth_rad`` (DESIGN §1
    convention: from +Y towards +X) points to the top of the image and azimuth increases
    counter-clockwise on screen (with +Y north and +X east: north up, east left).
    To put the sun at the bottom use ``up_azimuth_rad = sun_azimuth + π``.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    up_azimuth_rad : float
        World azimuth shown at the top of the image, radians.

    Notes
    -----
    The equisolid projection is area-preserving: ``dΩ = (2/R²) dA``, so a pixel's solid
    angle is exactly ``2/R²`` times the area of the pixel inside the horizon circle
    (computed in closed form); they sum to 2π. Pixels wholly outside the circle are invalid:
    solid angle 0, never splatted. ``pixel_directions`` still returns unit vectors there
    (the same formula continued below the horizon up to θ = π).
    Bilinear splats weight the four neighbours by tent weight × covered pixel fraction and
    renormalise per point, so partially covered rim pixels do not flare.
    """

    def __init__(self, width, height, up_azimuth_rad=0.0):
        self.width, self.height = _check_size(width, height)
        self.up_azimuth_rad = float(up_azimuth_rad)
        self.radius_px = 0.5 * min(self.width, self.height)
        self.cx = 0.5 * self.width
        self.cy = 0.5 * self.height
        self._omega = None
        self._coverage = None

    def __repr__(self):
        return f"FisheyeProjection({self.width}, {self.height}, up_azimuth_rad={self.up_azimuth_rad!r})"

    def to_pixel(self, d):
        """Continuous pixel coordinates; valid for directions at or above the horizon."""
        d = _as_directions(d)
        z = np.clip(d[:, 2], -1.0, 1.0)
        theta = np.arccos(z)
        rho = self.radius_px * np.sqrt(2.0) * np.sin(0.5 * theta)
        alpha = np.arctan2(d[:, 0], d[:, 1]) - self.up_azimuth_rad
        x = self.cx - rho * np.sin(alpha)
        y = self.cy - rho * np.cos(alpha)
        valid = np.isfinite(x) & np.isfinite(y) & (z >= 0.0)
        valid &= (x >= 0.0) & (x < self.width) & (y >= 0.0) & (y < self.height)
        return x, y, valid

    def pixel_to_direction(self, x, y):
        """Direction at continuous pixel coordinates and ``dΩ/(dx dy)`` (0 outside the circle)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        dx = x - self.cx
        dy = y - self.cy
        rho = np.hypot(dx, dy)
        theta = 2.0 * np.arcsin(np.clip(rho / (self.radius_px * np.sqrt(2.0)), 0.0, 1.0))
        az = np.arctan2(-dx, -dy) + self.up_azimuth_rad
        s = np.sin(theta)
        d = np.stack([s * np.sin(az), s * np.cos(az), np.cos(theta)], axis=-1)
        jac = np.where(rho <= self.radius_px, 2.0 / self.radius_px**2, 0.0)
        return d, jac

    def coverage(self):
        """Fraction of each pixel's area inside the horizon circle, shape (H, W)."""
        R = self.radius_px
        xe = np.arange(self.width + 1) - self.cx
        ye = np.arange(self.height + 1) - self.cy
        X, Y = np.meshgrid(xe, ye)
        F = _disk_quadrant_area(X, Y, R)
        area = F[1:, 1:] - F[1:, :-1] - F[:-1, 1:] + F[:-1, :-1]
        return np.clip(area, 0.0, 1.0)

    def solid_angles(self):
        """Exact pixel solid angles, shape (H, W), sr; 0 outside the circle, sum 2π."""
        if self._omega is None:
            self._omega = self.coverage() * (2.0 / self.radius_px**2)
        return self._omega.copy()

    def _new_accumulator(self, mode, channels):
        return np.zeros((self.height * self.width,) + channels)

    def _finish(self, acc, mode):
        return acc.reshape((self.height, self.width) + acc.shape[1:])

    def _add_bilinear(self, acc, x, y, w):
        """Per-point tent weights × coverage, renormalised over the four neighbours."""
        W, H = self.width, self.height
        if self._coverage is None:
            self._coverage = self.coverage()
        cov = self._coverage
        fx = x - 0.5
        fy = y - 0.5
        c0 = np.floor(fx).astype(np.intp)
        r0 = np.floor(fy).astype(np.intp)
        tx = fx - c0
        ty = fy - r0
        corners = []
        total = np.zeros_like(x)
        for dr, wy in ((0, 1.0 - ty), (1, ty)):
            for dc, wx in ((0, 1.0 - tx), (1, tx)):
                r = np.clip(r0 + dr, 0, H - 1)
                c = np.clip(c0 + dc, 0, W - 1)
                t = wy * wx * cov[r, c]
                total += t
                corners.append((r * W + c, t))
        keep = total > 0.0
        scale = np.where(keep, 1.0, 0.0) / np.where(keep, total, 1.0)
        for flat, t in corners:
            f = t * scale
            acc += self._bincount(flat, w * (f[:, None] if w.ndim == 2 else f), H * W)
