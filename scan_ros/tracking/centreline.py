"""The manipulator's centreline as a smooth curve of known length from the base point.

The backbone does not stretch: from the base point, leaving it along the base's axis, it
runs exactly ``manipulator_length_m`` to the tip, and it bends smoothly (a few degrees per
millimetre at most). So instead of trusting the last points of a walk along the image, the
tracker fits one curve of that length to everything it measured along the tube and takes
its end as the tip: no image feature at the tip itself has to be right, and a stretch that
was hidden or read badly is bridged by the curve's smoothness.

The curve lives in the bending plane (metres). Its heading (the angle of its tangent) is
piecewise linear in arc length between ``knots`` evenly spaced knots, so its curvature is
constant between knots; the first knot is the base's own heading, fixed. Positions follow by
integrating the tangent on a fine grid (0.2 mm). :meth:`Centreline.fit` is a damped
Gauss-Newton least-squares fit of the knot headings to points seen on the tube (each
point's distance from the curve, measured along the curve's normal at its foot point) with
a small penalty on changes of curvature between knots, and robust weights (Tukey) so that a
few points off the tube do not bend it. Nothing here imports rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scan_ros.tracking.stats import median


@dataclass
class FitReport:
    """How well the fitted curve follows the points it was fitted to."""

    rms_m: float                  # RMS distance of the points kept (weight > 0)
    worst_m: float                # largest distance of a point kept
    kept: np.ndarray              # (k,) bool: points with a non-zero robust weight
    s_m: np.ndarray               # (k,) arc length of each point's foot on the curve
    residual_m: np.ndarray        # (k,) signed distance of each point (left of travel +)


class Centreline:
    """Planar curve of fixed length from a base point and base heading (plane metres)."""

    GRID_M = 2e-4                 # integration step [m]
    # a fit step that turns no knot by more than this has converged (the tip moves well
    # under a micrometre per further step)
    CONVERGED_RAD = 1e-6

    def __init__(self, base_xz: np.ndarray, heading_rad: float, length_m: float,
                 knots: int = 19, beyond_m: float = 0.004) -> None:
        self.base = np.asarray(base_xz, float).reshape(2)
        self.heading0 = float(heading_rad)
        self.length = float(length_m)
        self.knots = int(knots)
        self.spacing = self.length / self.knots
        self.s, self._basis, self._second, self._hats = _grid(self.length, self.knots,
                                                              float(beyond_m))
        self.a = np.zeros(self.knots)           # heading of each knot minus heading0
        self._update()

    # --- geometry -----------------------------------------------------------------------
    def _update(self) -> None:
        step = self.GRID_M
        heading = self.heading0 + self._basis @ self.a
        d = np.empty((len(heading), 2))
        np.cos(heading, out=d[:, 0])
        np.sin(heading, out=d[:, 1])
        # points and unit tangents side by side (interpolated together by at())
        table = np.empty((len(heading) + 1, 4))
        points, tan = table[:, :2], table[:, 2:]
        points[0] = 0.0
        np.cumsum(d * step, axis=0, out=points[1:])
        points += self.base
        tan[0] = d[0]
        np.add(d[:-1], d[1:], out=tan[1:-1])
        tan[1:-1] *= 0.5
        tan[-1] = d[-1]
        tan /= np.sqrt(np.einsum('kd,kd->k', tan, tan))[:, None]
        self._table, self.points, self.tangents = table, points, tan
        self._heading = heading
        self._jac_cache = None          # computed when a fit step needs it

    def _jac(self, k: np.ndarray) -> np.ndarray:
        """d(point)/d(a_j) at grid points ``k`` (len(k), knots, 2): turning the heading at
        s' swings everything beyond it."""
        if self._jac_cache is None:
            heading = self._heading
            nrm = np.empty((len(heading), 2))
            np.sin(heading, out=nrm[:, 0])
            np.negative(nrm[:, 0], out=nrm[:, 0])
            np.cos(heading, out=nrm[:, 1])
            nrm *= self.GRID_M
            # each knot's hat is non-zero over a few grid steps only: its running sum is
            # taken over those (the same sums as over the whole grid, which adds zeros)
            rows, values, _ = self._hats
            sums = np.zeros((self.knots, rows.shape[1] + 1, 2))
            np.cumsum(values[:, :, None] * nrm[rows], axis=1, out=sums[:, 1:])
            self._jac_cache = sums.reshape(-1, 2)
        return np.take(self._jac_cache, self._hats[2][k], axis=0)

    def _index(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # np.minimum/np.maximum: np.clip's argument handling costs more than the clipping
        i = np.minimum(np.maximum(np.asarray(s, float) / self.GRID_M, 0.0),
                       len(self.s) - 1.000001)
        k = i.astype(int)
        return k, (i - k)[..., None]

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Points (k, 2) and unit tangents (k, 2) at arc lengths ``s`` (clamped to the grid,
        which runs ``beyond_m`` past the tip, straight on)."""
        p, t, _, _ = self._at(np.atleast_1d(np.asarray(s, float)))
        return p, t

    def _at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`at` and the grid index and fraction of each ``s``."""
        k, f = self._index(s)
        q = self._table[k] * (1.0 - f) + self._table[k + 1] * f
        t = q[:, 2:]
        return q[:, :2], t / np.sqrt(np.einsum('kd,kd->k', t, t))[:, None], k, f

    def normals(self, tangents: np.ndarray) -> np.ndarray:
        """Left normals (turned +90 deg) of tangents (k, 2)."""
        return tangents[:, ::-1] * _LEFT

    @property
    def tip(self) -> np.ndarray:
        return self.at(self.length)[0][0]

    @property
    def tip_tangent(self) -> np.ndarray:
        return self.at(self.length)[1][0]

    def polyline(self, count: int, end_m: float | None = None) -> np.ndarray:
        """``count`` points evenly spaced from the base to ``end_m`` (default the tip)."""
        return self.at(np.linspace(0.0, self.length if end_m is None else end_m, count))[0]

    def curvature(self) -> np.ndarray:
        """Curvature of each stretch between knots [1/m]."""
        full = np.concatenate([[0.0], self.a])
        return np.diff(full) / self.spacing

    # --- fitting ------------------------------------------------------------------------
    def set_from_polyline(self, points: np.ndarray) -> None:
        """Start from a polyline that begins at the base (headings along its own length)."""
        p = np.asarray(points, float)
        seg = np.diff(p, axis=0)
        ok = np.linalg.norm(seg, axis=1) > 1e-9
        seg = seg[ok]
        if len(seg) == 0:
            return
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
        ang = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        # the same turn as the base heading, whatever multiple of 2 pi atan2 picked
        ang += 2.0 * np.pi * np.round((self.heading0 - ang[0]) / (2.0 * np.pi))
        knots_s = np.arange(1, self.knots + 1) * self.spacing
        self.a = np.interp(knots_s, 0.5 * (s[:-1] + s[1:]), ang) - self.heading0
        self._update()

    def feet(self, points: np.ndarray, s_guess: np.ndarray, window_m: float = 0.0015
             ) -> tuple[np.ndarray, np.ndarray]:
        """Arc length of each point's nearest curve point near ``s_guess`` and its signed
        distance along the curve's left normal there."""
        s, r, _, _, _ = self._feet(np.asarray(points, float), s_guess, window_m)
        return s, r

    def _feet(self, pts: np.ndarray, s_guess: np.ndarray, window_m: float = 0.0015
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`feet`, and the grid index, fraction and left normal at each foot."""
        half = int(np.ceil(window_m / self.GRID_M))
        last = len(self.s) - 1
        k0 = np.minimum(np.maximum(np.round(np.asarray(s_guess) / self.GRID_M).astype(int),
                                   0), last)
        idx = np.minimum(np.maximum(k0[:, None] + _window(half), 0), last)
        diff = self.points[idx] - pts[:, None, :]
        d2 = np.einsum('kwd,kwd->kw', diff, diff)
        best = idx[np.arange(len(pts)), np.argmin(d2, axis=1)]
        # refine on the segment around the best grid point
        t = self.tangents[best]
        along = np.einsum('kd,kd->k', pts - self.points[best], t)
        s = np.minimum(np.maximum(self.s[best] + along, 0.0), self.s[-1])
        c, t, k, f = self._at(s)
        n = self.normals(t)
        return s, np.einsum('kd,kd->k', pts - c, n), k, f, n

    def fit(self, points: np.ndarray, s_guess: np.ndarray, weights: np.ndarray | None = None,
            smoothing: float = 1e-6, iterations: int = 4, floor_m: float = 2e-5
            ) -> FitReport:
        """Fit the knot headings to plane points (see the module docs).

        ``s_guess`` is each point's approximate arc length (a walk's own), ``weights`` their
        trust (0-1). ``smoothing`` weighs a change of heading slope between knots [m^2 per
        rad^2]. Points further than 4.7 robust standard deviations (at least
        ``floor_m``) from the curve get no weight.
        """
        pts = np.asarray(points, float)
        w0 = np.ones(len(pts)) if weights is None else np.asarray(weights, float)
        s = np.asarray(s_guess, float)
        reg = smoothing * (self._second.T @ self._second)
        tiny = 1e-12 * np.eye(self.knots)
        robust = np.ones(len(pts))
        used = w0 > 0
        for it in range(iterations):
            s, r, k, f, n = self._feet(pts, s)
            if it > 0:
                scale = max(1.4826 * median(np.abs(r[used])) if used.any() else 0.0,
                            floor_m)
                u = r / (4.685 * scale)
                robust = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
            w = w0 * robust
            jac = self._jac(k) * (1.0 - f[:, :, None]) + self._jac(k + 1) * f[:, :, None]
            jn = np.einsum('kmd,kd->km', jac, n)
            lhs = jn.T @ (w[:, None] * jn) + reg + tiny
            rhs = jn.T @ (w * r) - reg @ self.a
            # OpenCV's own Cholesky: numpy's LAPACK may spread a 19x19 solve over threads
            ok, step = cv2.solve(lhs, rhs.reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
            if not ok:
                break
            self.a = self.a + step.ravel()
            self._update()
            if float(np.max(np.abs(step))) < self.CONVERGED_RAD:
                break
        s, r = self.feet(pts, s)
        kept = (w0 * robust) > 0
        rk = r[kept]
        return FitReport(float(np.sqrt(np.mean(rk ** 2))) if len(rk) else np.inf,
                         float(np.max(np.abs(rk))) if len(rk) else np.inf, kept, s, r)


_LEFT = np.array([-1.0, 1.0])
_GRIDS: dict = {}
_WINDOWS: dict = {}


def _window(half: int) -> np.ndarray:
    """(1, 2 half + 1) offsets -half..half (kept: made once per size)."""
    got = _WINDOWS.get(half)
    if got is None:
        got = _WINDOWS[half] = np.arange(-half, half + 1)[None, :]
    return got


def _hats(basis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each knot's hat function is non-zero, to sum the curve's Jacobian over those
    grid steps only: (knots, m) grid rows and (knots, m) hat values (0 past the hat's
    end), and the (grid + 1, knots) index into the knots' running sums, flattened
    ((knots, m + 1); step 0 of each: the zero before a hat's first row), that gives the
    Jacobian at each grid point."""
    count, knots = basis.shape
    nz = basis != 0.0
    first = np.array([int(np.argmax(c)) if c.any() else count for c in nz.T])
    last = np.array([count - int(np.argmax(c[::-1])) if c.any() else count for c in nz.T])
    m = max(1, int(np.max(last - first)))
    rows = np.minimum(first[:, None] + np.arange(m)[None, :], count - 1)
    values = np.where(np.arange(m)[None, :] < (last - first)[:, None],
                      basis[rows, np.arange(knots)[:, None]], 0.0)
    gather = np.clip(np.arange(-1, count)[:, None] - first[None, :] + 1, 0, m)
    return rows, values, np.arange(knots)[None, :] * (m + 1) + gather


def _grid(length: float, knots: int, beyond: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """The integration grid, the knots' hat functions on it, the second-difference
    matrix of a curve's shape and where the hats are non-zero (:func:`_hats`): the same
    for every frame, kept, read-only."""
    key = (length, knots, beyond)
    got = _GRIDS.get(key)
    if got is not None:
        return got
    step = Centreline.GRID_M
    s = np.arange(0.0, length + beyond + 0.5 * step, step)
    mid = s[:-1] + 0.5 * step
    spacing = length / knots
    # hat functions of the knots 1..knots at the grid's midpoints (knot 0 is fixed);
    # past the last knot the heading stays (the last disk is straight)
    u = np.clip(mid / spacing, 0.0, float(knots))
    j = np.minimum(np.floor(u).astype(int), knots - 1)
    f = u - j
    basis = np.zeros((len(mid), knots + 1))
    rows = np.arange(len(mid))
    basis[rows, j] = 1.0 - f
    basis[rows, j + 1] += f
    # curvature changes between knots (second differences of the headings, knot 0 = 0)
    diff = np.zeros((knots - 1, knots + 1))
    for i in range(knots - 1):
        diff[i, i:i + 3] = (1.0, -2.0, 1.0)
    hats = _hats(basis[:, 1:])
    out = (s, basis[:, 1:], diff[:, 1:], hats)
    for a in (*out[:3], *hats):
        a.flags.writeable = False
    if len(_GRIDS) > 16:
        _GRIDS.clear()
    _GRIDS[key] = out
    return out
