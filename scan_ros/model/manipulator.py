"""The whole manipulator: cables with knot friction, loads on every joint, kinematics.

Paper Section II-C, generalised as documented in :mod:`scan_ros.model`:

* Kinematics (Eqs. 18-20, corrected): joint j's base frame sits on the top of disk j-1
  (the base for j = 1, at height h_0, Eq. 20's A_0). Its output link centre is at
  (h_b + da_j, db_j) in that frame, rotated by theta_j, and the disk adds h_d along the
  rotated axis, so A_tip = A_0 prod_j (A_j A_d) with A_j = [R_y(theta_j), (db_j, 0,
  h_b + da_j)]. As printed (Eq. 19 with displacements only) the chain would be h_0 + h_d long.
* Cables (Eqs. 12-16): each cable runs from its exit in the base (offset r, leaving along
  the axis) through routing knots on every other disk (disks 1, 3, ..., 19) to its anchor
  on the tip disk, as straight chords between guide points. At every guide point the
  tension changes by the capstan-like factor of Eqs. 14-15,
  T_out = T_in (cos(psi/2) - s mu sin(psi/2)) / (cos(psi/2) + s mu sin(psi/2)),
  with psi the angle between the chords (the paper's theta_i + theta_{i+1}, and theta_0 of
  Eq. 16 at the base) taken from the deformed geometry, and s = +1 while the cable is
  pulled (the paper's eta = 1), -1 while it is released. Eq. 14's index range should read
  i = 1 ... (n-1)/2 and mu_i in Eq. 15 is mu. (Evaluated as the identical
  (1 + cos psi - s mu |sin psi|) / (1 + cos psi + s mu |sin psi|), which needs no angle.)
* Segment loads (Eq. 17, generalised): the load on joint j is that of everything distal to
  it: each cable's tension along the chord crossing the joint, applied on that chord's line,
  plus the external tip force (constant direction, e.g. the stiffness test's stage) and tip
  moment, all carried through the deformed chain. Eq. 17 is this load at small angles.

The equilibrium of all joints is solved together by Newton's method on the 3n pose
unknowns (da, db, theta per joint) with the exact Jacobian (:mod:`scan_ros.model.chain`):
the beams (BCM), the chords' geometry (a joint moving the chord that crosses it), the knot
friction (a joint moving changes the wrap angles and so every tension distal of it) and the
tip force on the deformed chain. It stops when every residual entry is within tolerance
(1e-5 N, 1e-8 N m), which bounds the result to about 1e-7 relative of the exact equilibrium
whatever path the iteration took.

* Cold (no ``initial``): at the straight shape the cable and tip loads, their residual and
  their Jacobian are linear in the tensions and the tip load, so the first Newton step is
  assembled from a residual and Jacobian per unit load precomputed at construction.
* Warm (``initial`` a Shape of this model): on a ramp, the loads moving on along one line
  with the same friction direction, the first guess is the cubic extrapolation of the last
  four solutions, within the tolerance at once for steps like 0.05 N. Otherwise the first
  step is Newton's from the previous solution, whose residual under the new loads needs no
  evaluation (at a fixed shape the loads are linear in the tensions and the tip load).
* Then chord steps (the last factorised Jacobian) while they contract fast, a fresh Jacobian
  when they do not; a solution more than 0.01 rad per joint from the pose its Jacobian was
  factorised at gets a fresh one for the next warm start. ``Shape.iterations`` counts the
  residual evaluations.
* Hard cases. Compressive tip loads can make the loaded straight shape nearly singular, so
  a first step larger than ``max_angle_step_rad`` is taken with the unloaded beams'
  Jacobian instead. Newton's method can cycle (across the kink of the friction where a wrap
  angle changes sign); a solve that does not converge is retried by loading proportionally
  from the straight shape in steps, and only then raises SolveError. Some loads (a
  compressive tip force against the cable moment) have several equilibria; a cold solve
  returns one of them, a warm-started ramp follows its loading path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetrs as _getrs

from scan_ros.model.chain import Chain, Evaluation, Loads
from scan_ros.model.joint import joint_geometry
from scan_ros.model.parameters import ManipulatorParameters
from scan_ros.model.shape import Shape


class SolveError(RuntimeError):
    """The static solve did not converge (one-line message with the load case)."""


@dataclass(frozen=True)
class TensionSensitivity:
    """How a solved shape changes with each cable's tension (at fixed tip load, friction)."""

    angle_per_n: np.ndarray     # (cables,) d bending angle / d tension [rad/N]
    tip_per_n: np.ndarray       # (cables, 3) d tip position (x, y, z) / d tension [m/N]


class _Inverse:
    """LU factors of a Jacobian, for Newton and chord steps."""

    __slots__ = ('lu', 'piv', 'angles')

    def __init__(self, jacobian: np.ndarray, angles: np.ndarray) -> None:
        self.lu, self.piv, _ = _getrf(jacobian, overwrite_a=True)
        self.angles = angles                      # joint angles it was computed at

    def step(self, res: np.ndarray) -> np.ndarray:
        return _getrs(self.lu, self.piv, res)[0]


@dataclass
class _State:
    """What a Shape carries for the next warm start (Shape.solver_state)."""

    token: object           # the model that made it
    ev: Evaluation          # the converged evaluation
    inverse: _Inverse       # LU of a recent Jacobian
    poses: np.ndarray       # (k, 3n) recent solutions on the same friction, newest first
    path: tuple             # their load vectors


PATH_POINTS = 4     # solutions a warm start extrapolates from (cubic)


class ScanModel:
    """Static model of the SCAN manipulator for one parameter set (see module docs)."""

    # Tolerances: a joint is about 0.055 N m/rad, so 1e-8 N m is 2e-7 rad per joint, under
    # 0.2 um at the tip; 1e-5 N moves a link centre by well under a nanometre.
    force_tol_n = 1e-5
    moment_tol_nm = 1e-8
    max_iterations = 60          # residual evaluations before giving up
    max_angle_step_rad = 0.25
    chord_contraction = 0.1      # keep a factorised Jacobian while steps shrink this fast
    refactor_drift_rad = 0.01    # refactorise at a solution this far from the Jacobian's pose
    extrapolation_limit = 1e3    # a worse extrapolated guess is dropped for a Newton step
    continuation_budget = 600    # evaluations the proportional-loading fallback may spend

    def __init__(self, params: ManipulatorParameters) -> None:
        self.params = params
        self.geometry = joint_geometry(params)
        n = params.sections
        self.n = n
        self._chain = chain = Chain(params, self.geometry, self.force_tol_n, self.moment_tol_nm)
        self.n_segments = chain.n_segments
        self._evaluate, self._jacobian = chain.evaluate, chain.jacobian
        self._scale = chain.scale
        self._token = object()
        self._setup_straight()
        self._straight = self.solve(0.0, 0.0)
        self.straight_cable_lengths_m = self._straight.cable_lengths_m.copy()

    # ------------------------------------------------------------------ set-up
    def _setup_straight(self) -> None:
        """Residual and Jacobian of the straight shape per unit load (both are linear)."""
        m = 3 * self.n
        x0 = np.zeros(m)
        base = []
        cables = self._chain.n_cables
        for q in range(-1, cables + 3):
            tensions = [0.0] * cables
            force, moment = 0j, 0.0
            if 0 <= q < cables:
                tensions[q] = 1.0
            elif q == cables:
                force = 1.0 + 0j
            elif q == cables + 1:
                force = 1j
            elif q == cables + 2:
                moment = 1.0
            ev = self._evaluate(x0, Loads(tuple(tensions), (1.0,) * cables, force, moment,
                                          self._chain.friction((1.0,) * cables)))
            base.append((ev.res, self._jacobian(ev)))
        res0, jac0 = base[0]
        self._straight_res = [res0] + [r - res0 for r, _ in base[1:]]
        self._straight_jac = [jac0] + [jm - jac0 for _, jm in base[1:]]
        self._straight_inverse = _Inverse(jac0.copy(), x0[2 * self.n:])

    # ------------------------------------------------------------------ solve
    def _loads(self, tension_a_n, tension_b_n, tip_force_n, tip_moment_nm, sliding) -> Loads:
        cables = self._chain.n_cables
        tensions = (float(tension_a_n), float(tension_b_n))[:cables]
        if not all(math.isfinite(t) and t >= 0.0 for t in tensions):
            raise SolveError(f'cable tensions must be finite and >= 0 N, got {list(tensions)}')
        try:
            fx, fy, fz = (float(f) for f in tip_force_n)
            moment = float(tip_moment_nm)
            ok = all(math.isfinite(v) for v in (fx, fy, fz, moment))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise SolveError('tip force must be three finite numbers and the moment finite')
        if isinstance(sliding, (int, float)):
            slide = (float(sliding),) * cables
        else:
            try:
                slide = tuple(float(v) for v in np.broadcast_to(
                    np.asarray(sliding, dtype=float), (cables,)))
            except (TypeError, ValueError):
                slide = ()
        if len(slide) != cables or any(v not in (1.0, -1.0) for v in slide):
            raise SolveError(f'sliding must be +1 (pulled) or -1 (released) per cable, '
                             f'got {sliding!r}')
        return Loads(tensions, slide, complex(fz, fx), moment, self._chain.friction(slide),
                     (fx, fy, fz))

    def _predicted_residual(self, state: _State, loads: Loads) -> np.ndarray:
        """Exact residual of ``loads`` at the state's pose (loads are linear at fixed shape)."""
        ev = state.ev
        res = ev.res
        if loads.tensions != ev.loads.tensions:
            change = np.array(loads.tensions) - ev.loads.tension_col[:, 0]
            res = res - self._chain.local_loads(ev, (ev.segu * -change[:, None]) * ev.u)
        dforce = loads.force - ev.loads.force
        dmoment = loads.moment - ev.loads.moment
        if dforce or dmoment:
            n = self.n
            tip = np.empty(3 * n)
            np.multiply(ev.z_conj[:-1], dforce, out=tip[:2 * n].view(complex))
            tip[2 * n:] = ((ev.origin[-1] - ev.centre).conj() * dforce).imag + dmoment
            res = res - tip
        return res

    def _straight_start(self, loads: Loads):
        """Residual and LU of the Jacobian of the straight shape under ``loads``."""
        weights = list(loads.tensions) + [loads.force.real, loads.force.imag, loads.moment]
        res = self._straight_res[0].copy()
        jac = None
        for w, r, jm in zip(weights, self._straight_res[1:], self._straight_jac[1:],
                            strict=True):
            if w != 0.0:
                res += w * r
                jac = self._straight_jac[0] + w * jm if jac is None else jac + w * jm
        return res, (self._straight_inverse if jac is None
                     else _Inverse(jac, self._straight_inverse.angles))

    def solve(self, tension_a_n: float = 0.0, tension_b_n: float = 0.0,
              tip_force_n: Sequence[float] = (0.0, 0.0, 0.0), tip_moment_nm: float = 0.0,
              sliding: float | Sequence[float] = 1.0, initial: Shape | None = None) -> Shape:
        """Equilibrium shape for the cable tensions [N] and the external tip load.

        ``tip_force_n`` = (fx, fy, fz) in scan_base [N]; the planar model carries the
        out-of-plane fy rigidly (the joints' out-of-plane stiffness is far higher, paper
        Sec. II-A), so fy does not deflect it. ``tip_moment_nm`` is about +y.
        ``sliding``: +1 while the cables are pulled, -1 while released (one value or one per
        cable). ``initial``: a previous Shape to warm-start from (its pose and Jacobian).
        """
        loads = self._loads(tension_a_n, tension_b_n, tip_force_n, tip_moment_nm, sliding)
        # absurd loads (1e308 N) overflow on the way to a SolveError: no numpy warnings
        with np.errstate(all='ignore'):
            try:
                return self._solve(loads, initial)
            except SolveError as failure:
                shape = self._continued(loads)
                if shape is None:
                    raise failure from None
                return shape

    def tension_sensitivity(self, shape: Shape, exact: bool = True) -> TensionSensitivity:
        """d(bending angle)/dT and d(tip)/dT of each cable at ``shape`` (a Shape of this model).

        Implicit differentiation of the equilibrium: at a fixed pose the loads are linear in
        the tensions, so dx/dT = -J^-1 dres/dT with the residual's Jacobian J; the tip moves
        with every link shift along its joint's base frame and turns about each link centre
        with its joint angle. ``exact``: J at the shape itself (else the LU the solver kept
        for warm starts, computed within ``refactor_drift_rad`` of it: a few % off).
        """
        state = getattr(shape, 'solver_state', None)
        if not (isinstance(state, _State) and state.token is self._token):
            raise SolveError('tension_sensitivity needs a Shape solved by this model')
        ev = state.ev
        n = self.n
        inverse = (_Inverse(self._jacobian(ev), ev.x[2 * n:]) if exact else state.inverse)
        cables = self._chain.n_cables
        angle = np.empty(cables)
        tip = np.zeros((cables, 3))
        arm = ev.origin[-1] - ev.centre                 # tip - link centre, per joint
        for q in range(cables):
            unit = np.zeros_like(ev.u)
            unit[q] = -ev.segu[q] * ev.u[q]             # chord forces per newton on cable q
            dx = inverse.step(self._chain.local_loads(ev, unit))
            dtheta = dx[2 * n:]
            dtip = np.sum(ev.z[:-1] * dx[:2 * n].view(complex)) + 1j * np.sum(arm * dtheta)
            angle[q] = float(np.sum(dtheta))
            tip[q, 0], tip[q, 2] = dtip.imag, dtip.real
        return TensionSensitivity(angle, tip)

    def _continued(self, loads: Loads) -> Shape | None:
        """The equilibrium reached by loading proportionally from the unloaded straight shape.

        The fallback when Newton's method does not converge on its own (near-singular
        compressed shapes, cycling across the kink of the friction where a wrap angle changes
        sign): steps of 1/8 of the loads, each warm-started from the last, halved where one
        fails. Where loads have several equilibria this also picks the one on that path.
        """
        shape, done, step, spent = self._straight, 0.0, 1.0 / 8.0, 0
        while done < 1.0:
            target = min(1.0, done + step)
            try:
                shape = self._solve(loads.scaled(target), shape)
                done = target
                spent += shape.iterations
            except SolveError:
                spent += self.max_iterations
                step *= 0.5
            if step < 1.0 / 64.0 or spent > self.continuation_budget:
                return None
        shape.iterations = spent
        return shape

    def _solve(self, loads: Loads, initial: Shape | None) -> Shape:
        state = getattr(initial, 'solver_state', None)
        if not (isinstance(state, _State) and state.token is self._token):
            state = None
        evaluations = 0
        if state is not None:
            # on a ramp: the extrapolated path, almost always converged at once; a guess
            # that is far off (a jump in the loads) is dropped for a Newton step
            guess = self._extrapolated(state, loads)
            if guess is not None:
                ev = self._evaluate(guess, loads)
                evaluations = 1
                if ev.worst <= self.extrapolation_limit:
                    return self._iterate(ev, state.inverse, math.inf, evaluations, state)
        ev, x, res, inverse = self._start(initial, state, loads)
        evaluations += ev is not None
        worst = float((np.abs(res) * self._scale).max())
        if worst <= 1.0:
            if ev is None:
                ev = self._evaluate(x, loads)      # the output needs the shape's details
                evaluations += 1
            if ev.worst <= 1.0:
                return self._shape(ev, inverse, evaluations, state)
            res, worst = ev.res, ev.worst
        if inverse is None:
            inverse = _Inverse(self._jacobian(ev), x[2 * self.n:])
        step = inverse.step(res)
        if inverse is not self._straight_inverse and initial is None \
                and float(np.abs(step[2 * self.n:]).max()) > self.max_angle_step_rad:
            # the loaded straight shape's linearisation predicts more than a step can take
            # (compressive loads near buckling make it nearly singular): the unloaded
            # beams' Jacobian gives a modest first step the exact Jacobians then take on
            inverse = self._straight_inverse
            step = inverse.step(res)
        ev = self._evaluate(x - self._limited(step), loads)
        return self._iterate(ev, inverse, worst, evaluations + 1, state)

    def _start(self, initial: Shape | None, state: _State | None, loads: Loads) -> tuple:
        """(evaluation or None, pose, its residual under ``loads``, inverse or None)."""
        n = self.n
        if state is not None:
            x = state.ev.x
            if loads.sliding == state.ev.loads.sliding:
                return None, x, self._predicted_residual(state, loads), state.inverse
            ev = self._evaluate(x, loads)
            return ev, x, ev.res, state.inverse
        if initial is not None and initial.joint_angles_rad.shape == (n,):
            x = np.empty(3 * n)
            x[:2 * n] = np.asarray(initial.joint_offsets_m, dtype=float)[:, ::-1].reshape(-1)
            x[2 * n:] = initial.joint_angles_rad
            ev = self._evaluate(x, loads)
            return ev, x, ev.res, None
        res, inverse = self._straight_start(loads)
        return None, np.zeros(3 * n), res, inverse

    def _iterate(self, ev: Evaluation, inverse: _Inverse, worst: float, evaluations: int,
                 state: _State | None) -> Shape:
        """Newton and chord steps from ``ev`` (``worst``: the residual before it)."""
        fresh = True        # the inverse is the Jacobian's at the start (or stands in for it)
        while True:
            ratio = ev.worst / worst
            worst = ev.worst
            if worst <= 1.0:
                return self._shape(ev, inverse, evaluations, state)
            if evaluations >= self.max_iterations or not math.isfinite(worst):
                break
            # chord steps while they contract fast enough, else a fresh Jacobian
            if ratio <= self.chord_contraction and (fresh or ratio * worst <= 1.0):
                fresh = False
            else:
                inverse = _Inverse(self._jacobian(ev), ev.x[2 * self.n:])
                fresh = True
            ev = self._evaluate(ev.x - self._limited(inverse.step(ev.res)), ev.loads)
            evaluations += 1
        loads = ev.loads
        tensions = ', '.join(f'{name} {t:.3g} N'
                             for name, t in zip('ab', loads.tensions, strict=False))
        raise SolveError(f'static solve did not converge (tension {tensions}, tip force '
                         f'{list(loads.tip_force)} N, residual {worst:.3g} x tolerance)')

    def _limited(self, step: np.ndarray) -> np.ndarray:
        """The step, scaled down so that no joint turns by more than max_angle_step_rad."""
        biggest = float(np.abs(step[2 * self.n:]).max())
        if biggest > self.max_angle_step_rad:
            step *= self.max_angle_step_rad / biggest
        return step

    @staticmethod
    def _extrapolated(state: _State, loads: Loads) -> np.ndarray | None:
        """Cubic extrapolation of the equilibrium path to ``loads``, or None.

        Needs four recent solutions whose loads lie on one line with the new loads, in order
        along it, on the same friction direction (a ramp). The path's fourth-order term is
        then far below the tolerance for steps like 0.05 N, where a Newton step from the last
        solution leaves its second-order term (about 70 tolerances).
        """
        path = state.path
        if len(path) < PATH_POINTS or loads.sliding != state.ev.loads.sliding:
            return None
        l0 = path[0]
        d = [a - b for a, b in zip(l0, path[1], strict=True)]
        norm = math.fsum(v * v for v in d)
        if norm == 0.0:
            return None
        tol = 1e-9 * max(1.0, max(abs(v) for v in l0))
        nodes = []
        for loads_i in (loads.vector, *path[1:]):
            rel = [a - b for a, b in zip(loads_i, l0, strict=True)]
            t = math.fsum(r * v for r, v in zip(rel, d, strict=True)) / norm
            if max(abs(r - t * v) for r, v in zip(rel, d, strict=True)) > tol:
                return None
            nodes.append(t)
        s = nodes[0]
        nodes[0] = 0.0                                 # t of the newest solution
        if not 0.0 < s <= 4.0 or any(b >= a for a, b in zip(nodes[:-1], nodes[1:], strict=True)):
            return None
        weights = []
        for i, ti in enumerate(nodes):
            w = 1.0
            for k, tk in enumerate(nodes):
                if k != i:
                    w *= (s - tk) / (ti - tk)
            weights.append(w)
        return np.array(weights) @ state.poses

    @staticmethod
    def _path(ev: Evaluation, inverse: _Inverse, previous: _State | None) -> tuple:
        """Recent solutions on the current friction direction, newest first, and their loads.

        The pose is the solution improved by one more chord step (free: its residual is
        known), which keeps the solver's tolerance out of the extrapolation.
        """
        point = ev.x - inverse.step(ev.res)
        vector = ev.loads.vector
        if previous is None or ev.loads.sliding != previous.ev.loads.sliding:
            return point[None, :], (vector,)
        old_poses, old_path = previous.poses, previous.path
        if old_path and old_path[0] == vector:
            old_poses, old_path = old_poses[1:], old_path[1:]
        keep = min(len(old_path), PATH_POINTS - 1)
        poses = np.empty((keep + 1, point.size))
        poses[0] = point
        poses[1:] = old_poses[:keep]
        return poses, (vector, *old_path[:keep])

    def _shape(self, ev: Evaluation, inverse: _Inverse, evaluations: int,
               previous: _State | None) -> Shape:
        n = self.n
        if inverse is None or float(np.abs(ev.x[2 * n:] - inverse.angles).max()) \
                > self.refactor_drift_rad:
            inverse = _Inverse(self._jacobian(ev), ev.x[2 * n:])
        frames = self._chain.frame_template.copy()
        z, origin = ev.z, ev.origin
        frames[:, 0] = frames[:, 10] = z.real   # rotation about +y by phi: z -> (sin, 0, cos)
        frames[:, 2] = z.imag
        frames[:, 8] = ev.z_conj.imag
        frames[:, 3] = origin.imag
        frames[:, 11] = origin.real
        x = ev.x
        return Shape(
            joint_angles_rad=x[2 * n:].copy(),
            joint_offsets_m=x[:2 * n].reshape(n, 2)[:, ::-1].copy(),
            frames=frames.reshape(n + 1, 4, 4),
            segment_tensions_n=ev.segu * ev.loads.tension_col,
            peak_strain=self._chain.strain(ev.beam), cable_lengths_m=ev.length.sum(axis=1),
            converged=True, iterations=evaluations, residual=ev.worst,
            solver_state=_State(self._token, ev, inverse, *self._path(ev, inverse, previous)))
