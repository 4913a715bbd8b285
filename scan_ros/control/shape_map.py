"""The reachable shapes of one model, sampled densely for a control loop (no ROS).

Two antagonistic cables reach a one-parameter family of shapes (see
:mod:`scan_ros.model.inverse`), parametrised by the signed agonist tension ``u`` above the
antagonist's pretension (u > 0: cable a pulls, bending toward +x). The knot friction makes
two such families: the *loading* branch (the agonist pulled, its knots sliding toward the
base; the antagonist paid out) and the *unloading* branch (the agonist released). At the
same bending angle their tips differ by millimetres at large angles, so every lookup names
its branch.

:class:`ShapeMap` solves each branch once along ``u`` (warm-started ramps of
``step_n``, out to the ends of the reachable set that :meth:`InverseModel.reachable` finds:
the tension limit or the strain limit) and then answers by interpolation in microseconds:
the tension for an angle, the angle, tip and peak strain of a tension, and the angle of a
tracked tip (its nearest point on a branch's tip curve). With 0.05 N steps the
interpolation is within 1e-4 deg and 1 um of the exact inverse.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from scan_ros.model.inverse import Bound, InverseModel, UnreachableGoalError
from scan_ros.model.manipulator import ScanModel

LOADING, UNLOADING = 1, -1
BRANCHES = (LOADING, UNLOADING)


@dataclass
class Curve:
    """One branch of the reachable family, sampled along u (ascending angle)."""

    u: np.ndarray            # (k,) signed agonist tension above the pretension [N]
    angle: np.ndarray        # (k,) bending angle [rad], increasing
    tip: np.ndarray          # (k, 2) tip (x, z) in scan_base [m]
    strain: np.ndarray       # (k,) peak beam strain [-]
    low: Bound               # the -x end (cable b agonist)
    high: Bound              # the +x end (cable a agonist)


@dataclass(frozen=True)
class TipOnCurve:
    """The point of a branch's tip curve nearest to a tip."""

    angle_rad: float
    tip_m: np.ndarray        # (2,) x, z
    distance_m: float        # from the given tip
    branch: int
    at_end: str              # '' inside, 'low' or 'high' at an end of the reachable set


def _bound_text(end: Bound, tension_limit_n: float, strain_limit: float) -> str:
    if end.reason == 'tension_limit':
        return (f'{tension_limit_n:g} N tension limit of cable {end.cable} '
                f'({math.degrees(end.angle_rad):.2f} deg)')
    return (f'{strain_limit:.2%} strain limit (cable {end.cable} side, '
            f'{math.degrees(end.angle_rad):.2f} deg)')


class ShapeMap:
    """Both friction branches of one model's reachable family (see the module docs).

    ``tension_limit_n``: the agonist stays strictly below it (the end of the reachable set).
    """

    def __init__(self, model: ScanModel, tension_limit_n: float, pretension_n: float = 0.0,
                 step_n: float = 0.05) -> None:
        if not (math.isfinite(step_n) and step_n > 0):
            raise ValueError(f'step_n must be > 0 N, got {step_n}')
        self.params = model.params
        self.tension_limit_n = float(tension_limit_n)
        self.pretension_n = float(pretension_n)
        self.strain_limit = float(model.params.strain_limit)
        inverse = InverseModel(model, tension_limit_n)
        inverse.load_case(pretension_n)                 # checks the pretension
        # the map keeps only arrays (it can be pickled to and from a worker process)
        self.curves = {branch: self._curve(model, inverse, branch, step_n)
                       for branch in BRANCHES}

    # ------------------------------------------------------------------ building
    def _side(self, model: ScanModel, inverse: InverseModel, branch: int, sign: float,
              step_n: float):
        # the agonist slides as the branch says, the antagonist the other way
        slide = (float(branch), float(-branch)) if sign > 0 else (float(-branch), float(branch))
        case = inverse.load_case(self.pretension_n, sliding=slide)
        low, high = inverse.reachable(case)
        end = high if sign > 0 else low
        span = abs(end.u_n)
        count = max(2, math.ceil(span / step_n - 1e-9) + 1)
        us = sign * np.linspace(0.0, span, count)
        shapes, shape = [], None
        for u in us:
            ta, tb = case.tensions(float(u))
            shape = model.solve(ta, tb, sliding=slide, initial=shape)
            shapes.append(shape)
        if end.reason == 'strain_limit' and shapes[-1].max_peak_strain > self.strain_limit:
            # the end's own bisection is looser than the limit: back off onto it
            lo, hi = float(us[-2]), float(us[-1])
            good = shapes[-2]
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                ta, tb = case.tensions(mid)
                trial = model.solve(ta, tb, sliding=slide, initial=good)
                if trial.max_peak_strain <= self.strain_limit:
                    lo, good = mid, trial
                else:
                    hi = mid
                if hi - lo < 1e-9:
                    break
            us[-1], shapes[-1] = lo, good
            end = replace(end, u_n=lo, angle_rad=float(good.bending_angle_rad))
        return us, shapes, end

    def _curve(self, model: ScanModel, inverse: InverseModel, branch: int,
               step_n: float) -> Curve:
        ua, sa, high = self._side(model, inverse, branch, 1.0, step_n)
        ub, sb, low = self._side(model, inverse, branch, -1.0, step_n)
        us = np.concatenate([ub[:0:-1], ua])
        shapes = sb[:0:-1] + sa
        angle = np.array([s.bending_angle_rad for s in shapes])
        if np.any(np.diff(angle) <= 0):
            raise ValueError('the bending angle does not grow with the agonist tension '
                             '(several equilibria?): no shape map')
        tip = np.array([s.tip_position_m[[0, 2]] for s in shapes])
        strain = np.array([s.max_peak_strain for s in shapes])
        return Curve(us, angle, tip, strain, low, high)

    # ------------------------------------------------------------------ lookups
    def reachable_rad(self, branch: int = LOADING) -> tuple[float, float]:
        c = self.curves[branch]
        return c.low.angle_rad, c.high.angle_rad

    def bounds(self, branch: int = LOADING) -> tuple[Bound, Bound]:
        c = self.curves[branch]
        return c.low, c.high

    def u_for_angle(self, angle_rad: float, branch: int) -> float:
        """Signed agonist tension for a bending angle (clamped to the reachable set)."""
        c = self.curves[branch]
        return float(np.interp(angle_rad, c.angle, c.u))

    def angle_for_u(self, u_n: float, branch: int) -> float:
        c = self.curves[branch]
        return float(np.interp(u_n, c.u, c.angle))

    def strain_for_u(self, u_n: float, branch: int) -> float:
        c = self.curves[branch]
        return float(np.interp(u_n, c.u, c.strain))

    def tip_for_angle(self, angle_rad: float, branch: int) -> np.ndarray:
        """(x, z) of the tip at a bending angle [m]."""
        c = self.curves[branch]
        return np.array([np.interp(angle_rad, c.angle, c.tip[:, 0]),
                         np.interp(angle_rad, c.angle, c.tip[:, 1])])

    def u_range(self, branch: int) -> tuple[float, float]:
        c = self.curves[branch]
        return float(c.u[0]), float(c.u[-1])

    def tensions(self, u_n: float) -> tuple[float, float]:
        """(cable a, cable b) [N] at the signed agonist tension ``u_n``."""
        p = self.pretension_n
        return (p + u_n, p) if u_n >= 0.0 else (p, p - u_n)

    def nearest(self, tip_m: Sequence[float], branch: int) -> TipOnCurve:
        """The point of ``branch``'s tip curve nearest to ``tip_m`` ((x, z) or (x, y, z))."""
        q = _xz(tip_m)
        c = self.curves[branch]
        a, b = c.tip[:-1], c.tip[1:]
        d = b - a
        length2 = np.einsum('ij,ij->i', d, d)
        t = np.clip(np.einsum('ij,ij->i', q - a, d) / np.where(length2 > 0, length2, 1.0),
                    0.0, 1.0)
        points = a + t[:, None] * d
        dist2 = np.einsum('ij,ij->i', points - q, points - q)
        i = int(np.argmin(dist2))
        angle = float(c.angle[i] + t[i] * (c.angle[i + 1] - c.angle[i]))
        end = 'low' if i == 0 and t[i] == 0.0 else \
            'high' if i == len(d) - 1 and t[i] == 1.0 else ''
        return TipOnCurve(angle, points[i].copy(), math.sqrt(float(dist2[i])), branch, end)

    def angle_of_tip(self, tip_m: Sequence[float]) -> TipOnCurve:
        """The bending angle of a tracked tip: its nearest point on the nearer branch.

        The two branches' tip curves part with the bending angle (0.3 mm at 90 deg for the
        shipped parameters), so the nearer one is the branch the knots hold the shape on,
        also while they stick after a reversal; where the curves coincide, so do the angles.
        """
        on = [self.nearest(tip_m, branch) for branch in BRANCHES]
        return min(on, key=lambda p: p.distance_m)

    # ------------------------------------------------------------------ goals
    def check_angle(self, angle_rad: float) -> None:
        """Raise :class:`UnreachableGoalError` for a goal the loading branch cannot reach.

        Goals are approached on the loading branch (the agonist pulled last), so its ends
        bound the goals: beyond the tension limit (the limit itself excluded) or the strain
        limit (reaching it allowed).
        """
        if not math.isfinite(angle_rad):
            raise ValueError(f'goal angle must be finite, got {angle_rad}')
        low, high = self.bounds(LOADING)
        for end, beyond in ((high, angle_rad >= high.angle_rad),
                            (low, angle_rad <= low.angle_rad)):
            if beyond and (end.reason == 'tension_limit' or angle_rad != end.angle_rad):
                raise UnreachableGoalError(
                    f'bending angle {math.degrees(angle_rad):.2f} deg is beyond the '
                    f'{_bound_text(end, self.tension_limit_n, self.strain_limit)}',
                    end.reason, (low.angle_rad, high.angle_rad))

    def project_tip(self, tip_m: Sequence[float]) -> TipOnCurve:
        """The reachable (loading-branch) tip nearest to a tip goal.

        Raises :class:`UnreachableGoalError` when that nearest point is an end of the
        reachable set and the goal lies beyond it (the curve would go on toward the goal).
        """
        q = _xz(tip_m)
        on = self.nearest(q, LOADING)
        if on.at_end:
            c = self.curves[LOADING]
            end = c.low if on.at_end == 'low' else c.high
            k = 0 if on.at_end == 'low' else -1
            tangent = c.tip[1] - c.tip[0] if k == 0 else c.tip[-1] - c.tip[-2]
            outward = -tangent if k == 0 else tangent
            if float(np.dot(q - on.tip_m, outward)) > 0.0:
                low, high = self.bounds(LOADING)
                raise UnreachableGoalError(
                    f'the point nearest to the tip goal {np.round(q * 1e3, 3).tolist()} mm '
                    f'lies beyond the {_bound_text(end, self.tension_limit_n, self.strain_limit)}',
                    end.reason, (low.angle_rad, high.angle_rad))
        return on


def _xz(tip_m: Sequence[float]) -> np.ndarray:
    v = np.asarray([float(x) for x in tip_m], dtype=float)
    if v.size == 3:
        v = v[[0, 2]]
    if v.size != 2 or not np.all(np.isfinite(v)):
        raise ValueError(f'a tip must be (x, z) or (x, y, z), finite, in m; got {list(tip_m)}')
    return v
