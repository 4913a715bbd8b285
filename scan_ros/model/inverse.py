"""Inverse static model: the cable tensions for a bending angle or for a tip position.

Two antagonistic cables in one plane give one degree of freedom. For a load case (the
antagonist's pretension, the tip load, the friction direction) the reachable shapes form a
one-parameter family, which this module parametrises by the signed agonist tension above the
pretension p:

    u >= 0: cable a at p + u, cable b at p        (bends toward +x)
    u <  0: cable a at p,     cable b at p - u    (bends toward -x)

The bending angle increases with u, and the tips form a curve in the bending plane (not an
area). The reachable part is bounded on each side by the tension limit (the agonist stays
strictly below it, as servo_node's ceiling requires) and by the strain limit (the model's
peak beam strain). :class:`InverseModel` keeps, per load case, a table of that family
(a warm-started ramp of u in ``table_step_n`` steps, with its ends at the limits); then

* ``for_angle``: Newton's method on theta(u) = goal, started from the table (or a previous
  solution), with the exact d theta / d u of :meth:`ScanModel.tension_sensitivity`;
* ``for_tip``: the reachable tip nearest to a goal point: the nearest point of the table's
  polyline, then Newton's method on the stationarity of the distance, (tip(u) - goal) .
  tip'(u) = 0, with a secant estimate of the curvature term.

A goal beyond the reachable set is refused with :class:`UnreachableGoalError` (its ``reason``
names the bound: ``'tension_limit'`` or ``'strain_limit'``), never clipped. A tip goal whose
nearest point of the whole curve lies beyond a bound is refused the same way; one off the
curve gets its projection, with ``projection_distance_m``.

Each solution is an equilibrium of the forward model at the returned tensions: a forward
``ScanModel.solve`` with them (and the same tip load and sliding) gives the same shape.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from scan_ros.model.manipulator import ScanModel, SolveError
from scan_ros.model.shape import Shape


class UnreachableGoalError(ValueError):
    """A goal outside the reachable set; ``reason`` is 'tension_limit' or 'strain_limit'."""

    def __init__(self, message: str, reason: str, reachable_rad: tuple[float, float]) -> None:
        super().__init__(message)
        self.reason = reason
        self.reachable_rad = reachable_rad     # (lowest, highest) reachable bending angle


@dataclass(frozen=True)
class LoadCase:
    """What the inverse holds fixed: antagonist pretension, tip load, friction direction.

    ``sliding`` is per cable as in :meth:`ScanModel.solve`: +1 for a cable being pulled in,
    -1 for one paying out. Bending further toward +x pulls cable a while b pays out at its
    pretension: (+1, -1); coming back reverses both. A cable at 0 N has no friction, so
    with no pretension only the agonist's value matters. Cases are hashable and each one's
    table is kept: use the commanded pretension, not a measured one that changes every
    sample.
    """

    pretension_n: float = 0.0
    tip_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tip_moment_nm: float = 0.0
    sliding: tuple[float, float] = (1.0, 1.0)    # per cable: +1 pulled, -1 released

    def tensions(self, u: float) -> tuple[float, float]:
        """(tension a, tension b) at the signed agonist tension ``u`` above the pretension."""
        p = self.pretension_n
        return (p + u, p) if u >= 0.0 else (p, p - u)


@dataclass(frozen=True)
class Bound:
    """One end of the reachable set."""

    u_n: float                 # signed agonist tension above the pretension at the end
    angle_rad: float
    reason: str                # 'tension_limit' (exclusive) or 'strain_limit' (inclusive)
    cable: str                 # the agonist at this end, 'a' or 'b'


@dataclass
class InverseSolution:
    """Tensions for a goal and the forward shape they give (SI units, scan_base)."""

    tension_a_n: float
    tension_b_n: float
    shape: Shape
    load_case: LoadCase
    u_n: float                                  # signed agonist tension above pretension
    goal_angle_rad: float | None = None
    goal_tip_m: np.ndarray | None = None        # (3,)
    projection_distance_m: float = 0.0          # goal tip to the reached tip
    solves: int = 0                             # forward solves this inverse spent
    reachable_rad: tuple[float, float] = (math.nan, math.nan)

    @property
    def bending_angle_rad(self) -> float:
        return self.shape.bending_angle_rad

    @property
    def tip_position_m(self) -> np.ndarray:
        return self.shape.tip_position_m

    @property
    def peak_strain(self) -> float:
        return self.shape.max_peak_strain

    @property
    def agonist(self) -> str:
        """The cable pulling above the pretension: 'a', 'b' or '' (both at pretension)."""
        return 'a' if self.u_n > 0 else 'b' if self.u_n < 0 else ''

    def as_dict(self) -> dict:
        """The JSON record of ``scan_model inverse`` (SI keys)."""
        return {
            'tension_a_n': self.tension_a_n, 'tension_b_n': self.tension_b_n,
            'bending_angle_rad': self.bending_angle_rad,
            'bending_angle_deg': math.degrees(self.bending_angle_rad),
            'tip_position_m': self.tip_position_m.tolist(),
            'projection_distance_m': self.projection_distance_m,
            'goal_angle_rad': self.goal_angle_rad,
            'goal_tip_m': None if self.goal_tip_m is None else self.goal_tip_m.tolist(),
            'peak_strain': self.peak_strain, 'agonist': self.agonist,
            'pretension_n': self.load_case.pretension_n,
            'reachable_angle_rad': list(self.reachable_rad),
        }


@dataclass
class _Table:
    """The reachable family of one load case, sampled along u (ascending)."""

    u: np.ndarray
    angle: np.ndarray
    tip: np.ndarray            # (k, 3)
    shapes: list[Shape] = field(repr=False)
    low: Bound
    high: Bound

    def nearest_shape(self, u: float) -> Shape:
        return self.shapes[int(np.argmin(np.abs(self.u - u)))]


class InverseModel:
    """Tensions for bending-angle and tip goals of one forward model (see module docs).

    ``tension_limit_n``: the agonist stays strictly below it (use servo_node's
    ``tension_limit_n`` or less). The strain limit is the model parameters'.
    """

    # The forward solve stops within its residual tolerance, which leaves the bending angle
    # a few 1e-6 rad from the exact equilibrium (solves from two nearby starts differ by up
    # to 4e-6 rad): the inverse stops at 1e-5 rad (0.4 um at the tip).
    angle_tol_rad = 1e-5           # |theta(u) - goal|
    tension_tol_n = 1e-6           # a Newton step this small has converged (~5e-7 rad)
    tip_tol_m = 1e-8               # tip - goal along the curve's tangent at a projection
    max_newton = 25                # forward solves per goal before giving up
    table_step_n = 0.5             # tension step of a load case's table
    max_tables = 8                 # load cases kept

    def __init__(self, model: ScanModel, tension_limit_n: float = 10.0) -> None:
        if not (math.isfinite(tension_limit_n) and tension_limit_n > 0):
            raise ValueError(f'tension_limit_n must be > 0 N, got {tension_limit_n}')
        self.model = model
        self.tension_limit_n = float(tension_limit_n)
        self.strain_limit = model.params.strain_limit
        self._tables: dict[LoadCase, _Table] = {}
        self._last_slopes: tuple | None = None

    # ------------------------------------------------------------------ load cases
    def load_case(self, pretension_n: float = 0.0,
                  tip_force_n: Sequence[float] = (0.0, 0.0, 0.0), tip_moment_nm: float = 0.0,
                  sliding: float | Sequence[float] = 1.0) -> LoadCase:
        """A checked :class:`LoadCase` (ValueError with one line if an argument is wrong)."""
        p = float(pretension_n)
        if not (math.isfinite(p) and 0.0 <= p < self.tension_limit_n):
            raise ValueError(f'pretension must be >= 0 N and below the {self.tension_limit_n:g} '
                             f'N tension limit, got {pretension_n}')
        force = tuple(float(f) for f in tip_force_n)
        if len(force) != 3 or not all(math.isfinite(f) for f in force + (tip_moment_nm,)):
            raise ValueError('tip force must be three finite numbers and the moment finite')
        slide = (float(sliding),) * 2 if isinstance(sliding, (int, float)) \
            else tuple(float(s) for s in sliding)
        if len(slide) != 2 or any(s not in (1.0, -1.0) for s in slide):
            raise ValueError(f'sliding must be +1 or -1 (one value or one per cable), '
                             f'got {sliding!r}')
        return LoadCase(p, force, float(tip_moment_nm), slide)

    def reachable(self, case: LoadCase) -> tuple[Bound, Bound]:
        """The two ends of the reachable set of a load case (lowest, highest angle)."""
        table = self._table(case)
        return table.low, table.high

    # ------------------------------------------------------------------ goals
    def for_angle(self, angle_rad: float, case: LoadCase | None = None,
                  initial: InverseSolution | None = None) -> InverseSolution:
        """Tensions that bend the manipulator to ``angle_rad`` (about +y, toward +x > 0).

        ``initial``: a previous solution of the same load case to start from (a control
        loop's last one). Raises :class:`UnreachableGoalError` beyond the reachable set and
        SolveError if the forward model fails.
        """
        case = case or self.load_case()
        goal = float(angle_rad)
        if not math.isfinite(goal):
            raise ValueError(f'goal angle must be finite, got {angle_rad}')
        table = self._table(case)
        self._check_angle(goal, table)
        u0 = float(np.interp(goal, table.angle, table.u))
        start, u_start = self._start(table, case, u0, initial)
        solution = self._solve_angle(goal, case, table, start, u_start)
        solution.goal_angle_rad = goal
        return solution

    def for_tip(self, tip_m: Sequence[float], case: LoadCase | None = None,
                initial: InverseSolution | None = None) -> InverseSolution:
        """Tensions for the reachable tip nearest to ``tip_m`` ((x, z) or (x, y, z) [m]).

        The result's ``projection_distance_m`` is the goal's distance from the reached tip.
        Raises :class:`UnreachableGoalError` when the nearest point of the whole curve lies
        beyond the tension or strain limit.
        """
        case = case or self.load_case()
        goal = np.asarray([float(v) for v in tip_m])
        if goal.size == 2:
            goal = np.array([goal[0], 0.0, goal[1]])
        if goal.size != 3 or not np.all(np.isfinite(goal)):
            raise ValueError(f'tip goal must be (x, z) or (x, y, z), finite, in m; got {tip_m}')
        table = self._table(case)
        u0 = self._nearest_on_polyline(table, goal)
        start, u_start = self._start(table, case, u0, initial)
        solution = self._solve_tip(goal, case, table, start, u_start)
        solution.goal_tip_m = goal
        return solution

    # ------------------------------------------------------------------ internals
    def _solve(self, case: LoadCase, u: float, initial: Shape | None) -> Shape:
        ta, tb = case.tensions(u)
        return self.model.solve(ta, tb, tip_force_n=case.tip_force_n,
                                tip_moment_nm=case.tip_moment_nm, sliding=case.sliding,
                                initial=initial)

    def _slopes(self, shape: Shape, u: float) -> list[tuple[float, np.ndarray, float]]:
        """(d theta / d u, d tip / d u, side) for the side(s) of u a step can take.

        Away from u = 0 one agonist moves; at u = 0 either cable can: both are returned
        (side +1: cable a pulls, -1: cable b), since the family has a kink there.
        """
        sens = self.model.tension_sensitivity(shape)
        out = []
        if u >= 0:
            out.append((float(sens.angle_per_n[0]), sens.tip_per_n[0], 1.0))
        if u <= 0:      # u = -(T_b - p): d/du = -d/dT_b
            out.append((-float(sens.angle_per_n[1]), -sens.tip_per_n[1], -1.0))
        return out

    def _start(self, table: _Table, case: LoadCase, u0: float,
               initial: InverseSolution | None) -> tuple[Shape, float]:
        """The shape to start from: the previous solution if it is of this load case and at
        least as close to u0 as the nearest table entry, else that entry."""
        nearest = table.nearest_shape(u0)
        u_near = float(table.u[int(np.argmin(np.abs(table.u - u0)))])
        if initial is not None and initial.load_case == case \
                and abs(initial.u_n - u0) <= abs(u_near - u0):
            return initial.shape, initial.u_n
        return nearest, u_near

    def _clamp(self, u: float, table: _Table) -> float:
        """u within the reachable set (the tension limit itself excluded)."""
        lo, hi = table.low.u_n, table.high.u_n
        eps = 1e-9
        if table.low.reason == 'tension_limit':
            lo += eps
        if table.high.reason == 'tension_limit':
            hi -= eps
        return min(max(u, lo), hi)

    def _solution(self, case: LoadCase, shape: Shape, u: float, solves: int,
                  table: _Table) -> InverseSolution:
        ta, tb = case.tensions(u)
        return InverseSolution(ta, tb, shape, case, u, solves=solves,
                               reachable_rad=(table.low.angle_rad, table.high.angle_rad))

    def _side_slopes(self, shape: Shape, u: float) -> dict[float, tuple[float, np.ndarray]]:
        """Slopes per side, remembered for the last shape (a warm start begins there)."""
        last = self._last_slopes
        if last is not None and last[0] is shape and last[1] == u:
            return last[2]
        slopes = {side: (angle, tip) for angle, tip, side in self._slopes(shape, u)}
        self._last_slopes = (shape, u, slopes)
        return slopes

    def _solve_angle(self, goal: float, case: LoadCase, table: _Table, shape: Shape,
                     u: float) -> InverseSolution:
        """Newton on theta(u) = goal, bracketed (theta grows with u), bisecting when a step
        leaves the bracket; a step across u = 0 stops there first (the kink)."""
        lo, hi = table.low.u_n, table.high.u_n
        solves = 0
        for _ in range(self.max_newton):
            error = shape.bending_angle_rad - goal
            if abs(error) <= self.angle_tol_rad:
                return self._solution(case, shape, u, solves, table)
            if error > 0:
                hi = min(hi, u)
            else:
                lo = max(lo, u)
            side = (-1.0 if error > 0 else 1.0) if u == 0.0 else math.copysign(1.0, u)
            slope = self._side_slopes(shape, u)[side][0]
            new = u - error / slope if slope > 0 else math.nan
            if not (lo < new < hi):                   # also NaN
                new = 0.5 * (lo + hi)
            if u * new < 0:
                new = 0.0
            new = self._clamp(new, table)
            converged = abs(new - u) <= self.tension_tol_n
            u = new
            shape = self._solve(case, u, shape)
            solves += 1
            if converged:
                return self._solution(case, shape, u, solves, table)
        raise SolveError(f'inverse solve for {math.degrees(goal):.3f} deg did not converge in '
                         f'{self.max_newton} forward solves')

    def _solve_tip(self, goal: np.ndarray, case: LoadCase, table: _Table, shape: Shape,
                   u: float) -> InverseSolution:
        """Newton on h(u) = (tip(u) - goal) . tip'(u) = 0 (the distance's stationarity),
        h'(u) ~ |tip'|^2 + (tip - goal) . tip'' with tip'' from the last two iterates;
        bracketed by the table entries two on either side of the polyline's nearest point."""
        k = int(np.searchsorted(table.u, u))
        lo = float(table.u[max(k - 2, 0)])
        hi = float(table.u[min(k + 2, len(table.u) - 1)])
        solves = 0
        previous: tuple[float, np.ndarray] | None = None
        for _ in range(self.max_newton):
            offset = shape.tip_position_m - goal
            slopes = self._side_slopes(shape, u)
            if u == 0.0:
                # the kink: go the way the distance falls, stay if it rises both ways
                up, down = (float(np.dot(offset, slopes[side][1])) for side in (1.0, -1.0))
                side = 1.0 if up < 0 else -1.0 if down > 0 else 0.0
                if side == 0.0:
                    break
            else:
                side = math.copysign(1.0, u)
            tangent = slopes[side][1]
            h = float(np.dot(offset, tangent))
            if h > 0:
                hi = min(hi, u)
            elif h < 0:
                lo = max(lo, u)
            curvature = float(np.dot(tangent, tangent))
            if previous is not None and previous[0] != u and previous[0] * u >= 0:
                curvature += float(np.dot(offset, (tangent - previous[1]) / (u - previous[0])))
            previous = (u, tangent)
            raw = u - h / curvature if curvature > 0 else math.nan
            if raw >= hi and hi == table.high.u_n or raw <= lo and lo == table.low.u_n:
                new = hi if raw >= hi else lo         # try the end of the reachable set
            elif lo <= raw <= hi:
                new = raw
            else:                                     # also NaN
                new = 0.5 * (lo + hi)
            if u * new < 0:
                new = 0.0
            new = self._clamp(new, table)
            along = abs(h) / math.sqrt(float(np.dot(tangent, tangent)))   # m
            if abs(new - u) <= self.tension_tol_n or along <= self.tip_tol_m:
                for end in (table.low, table.high):
                    # at an end with the distance still falling beyond it: refuse
                    if abs(u - end.u_n) <= 1e-6 and h * end.u_n < 0 and along > self.tip_tol_m:
                        raise UnreachableGoalError(
                            f'the point nearest to the tip goal '
                            f'{np.round(goal * 1e3, 3).tolist()} mm lies beyond the '
                            f'{self._bound_text(end)}', end.reason,
                            (table.low.angle_rad, table.high.angle_rad))
                break
            u = new
            shape = self._solve(case, u, shape)
            solves += 1
        else:
            raise SolveError(f'inverse solve for the tip {goal.tolist()} m did not converge in '
                             f'{self.max_newton} forward solves')
        solution = self._solution(case, shape, u, solves, table)
        solution.projection_distance_m = float(np.linalg.norm(shape.tip_position_m - goal))
        return solution

    def _bound_text(self, end: Bound) -> str:
        if end.reason == 'tension_limit':
            return (f'{self.tension_limit_n:g} N tension limit of cable {end.cable} '
                    f'({math.degrees(end.angle_rad):.2f} deg)')
        return (f'{self.strain_limit:.2%} strain limit (cable {end.cable} side, '
                f'{math.degrees(end.angle_rad):.2f} deg)')

    def _check_angle(self, goal: float, table: _Table) -> None:
        for end, beyond in ((table.high, goal >= table.high.angle_rad),
                            (table.low, goal <= table.low.angle_rad)):
            exclusive = end.reason == 'tension_limit'
            at = goal == end.angle_rad
            if beyond and (exclusive or not at):
                raise UnreachableGoalError(
                    f'bending angle {math.degrees(goal):.2f} deg is beyond the '
                    f'{self._bound_text(end)}', end.reason,
                    (table.low.angle_rad, table.high.angle_rad))

    @staticmethod
    def _nearest_on_polyline(table: _Table, goal: np.ndarray) -> float:
        """u of the point of the table's polyline nearest to the goal (x, z)."""
        a, b = table.tip[:-1], table.tip[1:]
        d = b - a
        length2 = np.einsum('ij,ij->i', d, d)
        t = np.clip(np.einsum('ij,ij->i', goal - a, d) / np.where(length2 > 0, length2, 1.0),
                    0.0, 1.0)
        points = a + t[:, None] * d
        i = int(np.argmin(np.einsum('ij,ij->i', points - goal, points - goal)))
        return float(table.u[i] + t[i] * (table.u[i + 1] - table.u[i]))

    def _table(self, case: LoadCase) -> _Table:
        table = self._tables.get(case)
        if table is None:
            if len(self._tables) >= self.max_tables:
                self._tables.pop(next(iter(self._tables)))
            table = self._tables[case] = self._build_table(case)
        return table

    def _build_table(self, case: LoadCase) -> _Table:
        """Warm-started ramps from both cables at the pretension out to each side's bound."""
        middle = self._solve(case, 0.0, None)
        span = self.tension_limit_n - case.pretension_n
        sides = []
        for sign, cable in ((1.0, 'a'), (-1.0, 'b')):
            steps = max(1, math.ceil(span / self.table_step_n - 1e-9))
            us, shapes = [0.0], [middle]
            shape = middle
            bound = Bound(sign * span, math.nan, 'tension_limit', cable)
            for i in range(1, steps + 1):
                u = sign * min(span, i * self.table_step_n)
                shape = self._solve(case, u, shape)
                if shape.max_peak_strain > self.strain_limit:
                    u, shape = self._strain_crossing(case, us[-1], shapes[-1], u)
                    bound = Bound(u, shape.bending_angle_rad, 'strain_limit', cable)
                    us.append(u)
                    shapes.append(shape)
                    break
                us.append(u)
                shapes.append(shape)
            else:
                bound = Bound(us[-1], shapes[-1].bending_angle_rad, 'tension_limit', cable)
            sides.append((us, shapes, bound))
        (ua, sa, high), (ub, sb, low) = sides
        us = ub[:0:-1] + ua
        shapes = sb[:0:-1] + sa
        angle = np.array([s.bending_angle_rad for s in shapes])
        if np.any(np.diff(angle) <= 0):
            raise SolveError('the bending angle does not grow with the agonist tension for this '
                             'load case (several equilibria?): no inverse')
        return _Table(np.array(us), angle, np.array([s.tip_position_m for s in shapes]),
                      shapes, low, high)

    def _strain_crossing(self, case: LoadCase, u_ok: float, shape_ok: Shape,
                         u_over: float) -> tuple[float, Shape]:
        """The u in (u_ok, u_over] where the peak strain reaches the limit (bisection +
        secant on the strain, warm-started), returned on the safe side."""
        s_ok = shape_ok.max_peak_strain - self.strain_limit
        s_over = None
        shape = shape_ok
        for _ in range(40):
            if s_over is None:
                new = 0.5 * (u_ok + u_over)
            else:
                new = u_ok - s_ok * (u_over - u_ok) / (s_over - s_ok)
                if not min(u_ok, u_over) < new < max(u_ok, u_over):
                    new = 0.5 * (u_ok + u_over)
            shape = self._solve(case, new, shape)
            excess = shape.max_peak_strain - self.strain_limit
            if excess > 0:
                u_over, s_over = new, excess
            else:
                u_ok, s_ok, shape_ok = new, excess, shape
            if abs(u_over - u_ok) <= 1e-6 or -1e-9 <= s_ok <= 0:
                break
        return u_ok, shape_ok
