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
unknowns (da, db, theta per joint) with the exact Jacobian: the beams (BCM), the chords'
geometry (a joint moving the chord that crosses it), the knot friction (a joint moving
changes the wrap angles and so every tension distal of it) and the tip force on the
deformed chain. The cable and tip loads are linear in the tensions and the tip load at a
fixed shape, which the solver uses twice: the first Newton step from the straight shape
is assembled from matrices precomputed at construction (no evaluation needed), and a warm
start predicts the residual of the new loads at the previous shape exactly, so its first
step is free too. Near the solution the solver takes chord steps (the last factorised
Jacobian) while they contract fast and refactorises when they do not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetrs as _getrs

from scan_ros.model.joint import JointBatch, joint_geometry
from scan_ros.model.parameters import ManipulatorParameters
from scan_ros.model.shape import Shape


class SolveError(RuntimeError):
    """The static solve did not converge (one-line message with the load case)."""


class _Loads:
    """One load case in the solver's form (plain tuples for the bookkeeping, arrays for the
    evaluation)."""

    __slots__ = ('tensions', 'sliding', 'force', 'moment', 'vector', 'tension_col',
                 'smu_full', 'minus_2smu', 'tip_force')

    def __init__(self, tensions: tuple, sliding: tuple, force: complex, moment: float,
                 friction: tuple) -> None:
        self.tensions = tensions        # (cables,) [N]
        self.sliding = sliding          # (cables,) +1 pulled, -1 released
        self.force = force              # tip force, axial + i lateral (scan_base z + i x)
        self.moment = moment            # tip moment about +y
        self.vector = (*tensions, force.real, force.imag, moment)
        self.tension_col = np.array(tensions)[:, None]
        self.smu_full, self.minus_2smu = friction   # (cables, segments) s mu and -2 s mu
        self.tip_force = (force.imag, 0.0, force.real)   # as given, fy set by _loads

    def tip_moment(self, tip: complex) -> float:
        """Moment of the tip load about the origin."""
        return (tip.conjugate() * self.force).imag + self.moment


class _Evaluation:
    """Residual at one pose plus the intermediates the Jacobian and the output reuse."""

    __slots__ = ('x', 'loads', 'res', 'worst', 'z', 'z_conj', 'origin', 'centre', 'guides',
                 'length', 'u', 'u_conj', 'rel', 'one_cos', 'num', 'den', 'segu',
                 'chord_force', 'chord_moment', 'beam')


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
    ev: _Evaluation         # the converged evaluation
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

    def __init__(self, params: ManipulatorParameters) -> None:
        self.params = params
        self.geometry = joint_geometry(params)
        n = params.sections
        self.n = n
        self._joints = JointBatch(self.geometry, n)
        self._token = object()
        self._setup_kinematics(params)
        self._setup_cables(params)
        self._setup_jacobian()
        self._setup_straight()
        self._straight = self.solve(0.0, 0.0)
        self.straight_cable_lengths_m = self._straight.cable_lengths_m.copy()

    # ------------------------------------------------------------------ set-up
    def _setup_kinematics(self, p: ManipulatorParameters) -> None:
        """Constants of the solver's layout x = (da_0, db_0, ..., da_n-1, db_n-1, theta...)."""
        n = self.n
        self._scale = np.concatenate([np.full(2 * n, 1.0 / self.force_tol_n),
                                      np.full(n, 1.0 / self.moment_tol_nm)])
        # position in x (and in the residual) of (joint, component a / b / theta)
        j = np.arange(n)
        self._index = np.stack([2 * j, 2 * j + 1, 2 * n + j], axis=1)
        self._phi = np.zeros((n + 1, 3 * n))               # phi_j = theta_0 + ... + theta_j
        self._phi[1:, 2 * n:] = np.tril(np.ones((n, n)))
        self._chain = np.tril(np.ones((n + 1, n)), k=-1)   # origins = sums of the steps
        self._origin0 = np.zeros((n + 1, 2))
        self._origin0[:, 0] = p.base_height_m
        self._hb = np.full(n, p.backbone_height_m + 0j)
        self._hd = np.full(n, p.disk_height_m + 0j)
        frame = np.zeros((n + 1, 16))
        frame[:, 5] = frame[:, 15] = 1.0
        self._frame_template = frame

    def _setup_cables(self, p: ManipulatorParameters) -> None:
        n = self.n
        knots = p.knot_disks                           # 1-based disks with a guide point
        lower = [0] + knots[:-1]                       # chord c spans joints lower+1 .. knots[c]
        chord_of_joint = np.zeros(n, dtype=np.intp)
        for c, (lo, hi) in enumerate(zip(lower, knots, strict=True)):
            chord_of_joint[lo:hi] = c
        self._chord_of_joint = chord_of_joint
        self._chord_top = chord_of_joint + 1           # guide index of each chord's top
        self.n_segments = s = len(knots)
        self._sides = np.array(p.cables, dtype=float)
        cables = self._n_cables = len(self._sides)
        knot = np.array(knots) - 1                     # 0-based joint whose disk holds it
        self._knot_joint = np.tile(knot, (cables, 1))
        self._knot_frame = self._knot_joint + 1
        off = self._sides * p.cable_radius_m
        self._guide_offset = np.repeat((0.5 * p.disk_height_m + 1j * off)[:, None], s, axis=1)
        guides = np.empty((cables, s + 1), dtype=complex)
        guides[:, 0] = p.base_height_m + 1j * off      # the cable's exit from the base
        self._guide_template = guides
        self._friction_cache: dict = {}
        # pairs (j, k) of joints spanned by the same chord: joint k moves the chord loading j
        jv, kv = [], []
        for lo, hi in zip(lower, knots, strict=True):
            for j in range(lo, hi):
                for k in range(lo, hi):
                    jv.append(j)
                    kv.append(k)
        self._pair_j = np.array(jv, dtype=np.intp)
        self._pair_k = np.array(kv, dtype=np.intp)
        before = (self._pair_k < self._pair_j).astype(float)
        after = (self._pair_k > self._pair_j).astype(float)
        self._pair_after = after
        # the point whose offset to the chord top gives the moment change of a turn of k
        self._pair_ref = np.where(self._pair_k < self._pair_j, self._pair_j, self._pair_k)
        pairs = len(jv)
        self._pair_self = np.flatnonzero(self._pair_j == self._pair_k)   # (j, j) of each j
        coef = np.zeros((pairs, 3, cables + 2))       # slots: cables, frame turn, arm
        coef[:, 2, cables + 1] = 1.0
        self._coef_template = coef
        slots = np.zeros((pairs, cables + 2, 3))
        slots[:, cables, 2] = before
        self._slot_template = slots
        self._dlog_template = np.zeros((cables, s + 1))   # no wrap beyond the anchor

    def _setup_jacobian(self) -> None:
        n = self.n
        m = 3 * n
        index = self._index
        self._diag_index = (index[:, :, None] * m + index[:, None, :]).ravel()
        pj, pk = self._pair_j, self._pair_k
        self._pair_index = (index[pj][:, :, None] * m + index[pk][:, None, :]).ravel()
        c = self._chord_of_joint
        # flat gather indices (fancy indexing along axis 1 is slow and not C-ordered)
        cab = np.arange(self._n_cables)[:, None]
        segs = self.n_segments
        self._g_chord = cab * segs + c[None, :]             # (cables, segments) -> per joint
        self._g_foot = cab * (segs + 1) + c[None, :]        # (cables, guides) -> chord foot
        self._g_top = cab * (segs + 1) + c[None, :] + 1     # (cables, guides) -> chord top
        self._g_pj = cab * n + pj[None, :]                  # (cables, n) -> per pair
        self._g_pk = cab * n + pk[None, :]
        self._g_ref = cab * n + self._pair_ref[None, :]
        self._g_rows = cab[:, :, None] * m + index[pj].T[None]   # rows of joint j's loads
        order = index.ravel()                         # (joint, component) -> solver order
        # tension of the segment loading joint j changes with the wrap angles at the two
        # ends of the chord crossing joint k: both change it when c(j) > c(k), the lower
        # one when c(j) = c(k)
        beyond = np.zeros((m, m))                     # minus [c(j) > c(k)]
        beyond[np.ix_(order, order)] = -np.kron((c[:, None] > c[None, :]).astype(float),
                                                np.ones((3, 3)))
        self._beyond = beyond
        self._lower = np.tril(np.ones((n, n)), k=-1)
        self._upper_incl = np.triu(np.ones((n, n)))
        self._upper = np.triu(np.ones((n, n)), k=1)

    def _setup_straight(self) -> None:
        """Residual and Jacobian of the straight shape per unit load (both are linear)."""
        m = 3 * self.n
        x0 = np.zeros(m)
        base = []
        cables = self._n_cables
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
            ev = self._evaluate(x0, _Loads(tuple(tensions), (1.0,) * cables, force, moment,
                                           self._friction((1.0,) * cables)))
            base.append((ev.res, self._jacobian(ev)))
        res0, jac0 = base[0]
        self._straight_res = [res0] + [r - res0 for r, _ in base[1:]]
        self._straight_jac = [jac0] + [jm - jac0 for _, jm in base[1:]]
        self._straight_inverse = _Inverse(jac0.copy(), x0[2 * self.n:])

    # ------------------------------------------------------------------ evaluation
    def _evaluate(self, x: np.ndarray, loads: _Loads) -> _Evaluation:
        """Residual (beam loads minus external loads, each joint in its base frame) at x."""
        n = self.n
        ev = _Evaluation()
        ev.x = x
        ev.loads = loads
        theta = x[2 * n:]
        shift = x[:2 * n].view(complex)              # da + i db of every joint
        # kinematics: z = e^(i phi) of the frames (base top, then each disk top)
        phi = self._phi @ x
        zz = np.empty(2 * n + 2)
        np.cos(phi, out=zz[0::2])
        np.sin(phi, out=zz[1::2])
        z = zz.view(complex)
        z_conj = z.conj()
        to_centre = z[:-1] * (shift + self._hb)
        step = z[1:] * self._hd + to_centre
        origin = (self._chain @ step.view(float).reshape(n, 2) + self._origin0).view(complex)
        origin = origin.reshape(-1)
        centre = origin[:-1] + to_centre
        # cables: guide points (base exit, then a knot mid-disk), chords, wrap angles
        guides = self._guide_template.copy()
        np.add(centre[self._knot_joint], z[self._knot_frame] * self._guide_offset,
               out=guides[:, 1:])
        chord = guides[:, 1:] - guides[:, :-1]
        length = np.abs(chord)
        u = chord / length
        u_conj = u.conj()
        rel = np.empty_like(u)                        # e^(i psi) at each guide but the anchor
        rel[:, 0] = u[:, 0]                           # the cable leaves the base axially
        np.multiply(u[:, 1:], u_conj[:, :-1], out=rel[:, 1:])
        one_cos = rel.real + 1.0
        mu_sin = np.abs(rel.imag) * loads.smu_full
        num = one_cos - mu_sin
        den = one_cos + mu_sin
        segu = np.multiply.accumulate(num / den, axis=1)   # tension per newton at the base
        chord_force = (segu * loads.tension_col) * -u      # on everything distal of the chord
        chord_moment = (guides[:, 1:].conj() * chord_force).imag   # about the origin
        c = self._chord_of_joint
        force = self._sum_cables(chord_force)[c]
        if loads.force:
            force += loads.force
        external = np.empty(3 * n)
        moment = self._sum_cables(chord_moment)[c]
        if loads.force or loads.moment:
            moment += loads.tip_moment(origin[-1])
        np.subtract(moment, (centre.conj() * force).imag, out=external[2 * n:])
        np.multiply(z_conj[:-1], force, out=external[:2 * n].view(complex))
        res = np.empty(3 * n)
        beam = self._joints.evaluate(shift, z[1:] * z_conj[:-1], theta, res)
        res -= external
        ev.res = res
        ev.worst = float((np.abs(res) * self._scale).max())
        ev.z, ev.z_conj, ev.origin, ev.centre = z, z_conj, origin, centre
        ev.guides, ev.length, ev.u, ev.u_conj, ev.rel = guides, length, u, u_conj, rel
        ev.one_cos, ev.num, ev.den, ev.segu = one_cos, num, den, segu
        ev.chord_force, ev.chord_moment, ev.beam = chord_force, chord_moment, beam
        return ev

    def _sum_cables(self, a: np.ndarray) -> np.ndarray:
        return a[0] + a[1] if self._n_cables == 2 else a[0].copy()

    def _local_loads(self, ev: _Evaluation, chord_force: np.ndarray) -> np.ndarray:
        """(3n,) joint loads in the solver's order of chord forces (cables, segments)."""
        n = self.n
        c = self._chord_of_joint
        moment = (ev.guides[:, 1:].conj() * chord_force).imag
        force = self._sum_cables(chord_force)[c]
        out = np.empty(3 * n)
        np.multiply(ev.z_conj[:-1], force, out=out[:2 * n].view(complex))
        np.subtract(self._sum_cables(moment)[c], (ev.centre.conj() * force).imag,
                    out=out[2 * n:])
        return out

    def _jacobian(self, ev: _Evaluation) -> np.ndarray:
        """Exact d residual / d x (3n, 3n) at the evaluation's pose.

        Beams: block diagonal. Cables: a joint k moves the chord crossing it (its top), which
        changes the load on the joints j that chord spans (pairs (j, k) of the same chord),
        and turns that chord, which changes the wrap angles at its two ends and so, through
        the knot friction, the tension of every segment from that chord on (dense, below the
        chord diagonal). Tip force: dense, its arm and the joint frames turn.
        """
        n = self.n
        m = 3 * n
        loads = ev.loads
        beam = self._joints.jacobian(ev.beam)
        if not any(loads.tensions):
            big = np.zeros((m, m))
            big.reshape(-1)[self._diag_index] = beam.reshape(-1)
        else:
            big = self._cable_jacobian(ev, beam)
        if loads.force:
            # the tip force on the deformed chain: arms and joint frames turn with the joints
            tip_local = ev.z_conj[:-1] * loads.force
            dot = ((ev.origin[-1] - ev.centre).conj() * loads.force).real
            a, b, t = slice(0, 2 * n, 2), slice(1, 2 * n, 2), slice(2 * n, m)
            big[a, t] -= self._lower * tip_local.imag[:, None]
            big[b, t] += self._lower * tip_local.real[:, None]
            big[t, t] += self._upper_incl * dot[None, :] + self._lower * dot[:, None]
            big[t, a] -= self._upper * tip_local.imag[None, :]
            big[t, b] += self._upper * tip_local.real[None, :]
        return big

    def _cable_jacobian(self, ev: _Evaluation, beam: np.ndarray) -> np.ndarray:
        """Beam blocks plus the cables' terms (see :meth:`_jacobian`); arrays (cables, ...)."""
        n = self.n
        m = 3 * n
        cables = self._n_cables
        zc_before = ev.z_conj[:-1]
        # d(direction of the chord crossing joint k)/d(da_k, db_k, theta_k): (a, b) as the
        # float view of i conj(u) / |chord| . conj(z_{k-1}), theta from the chord top's arm
        arm = ev.guides.ravel()[self._g_top] - ev.centre              # chord top - C_k
        g_chord = self._g_chord
        dbeta_ab = ((1j * ev.u / ev.length).ravel()[g_chord] * zc_before).view(float)
        dbeta_t = ((ev.u_conj / ev.length).ravel()[g_chord] * arm).real
        fk = ev.chord_force.ravel()[g_chord]                           # on joint k's chord
        # pairs (j, k) of one chord: d(load on j)/d(beta_k) coefficients (pairs, 3, slots)
        pj, pk = self._pair_j, self._pair_k
        fp = fk.ravel()[self._g_pj]
        loc = zc_before[pj] * fp                       # cable force in joint j's frame
        coef = self._coef_template.copy()
        coef[:, 0, :cables] = -loc.imag.T
        coef[:, 1, :cables] = loc.real.T
        coef[:, 2, :cables] = (arm.ravel()[self._g_pj].conj() * fp).real.T
        loc_sum = self._sum_cables(loc)                # joint j's frame turns with k < j
        coef[:, 0, cables] = loc_sum.imag
        coef[:, 1, cables] = -loc_sum.real
        slots = self._slot_template.copy()
        g_pk = self._g_pk
        slots[:, :cables, :2] = dbeta_ab.reshape(-1, 2)[g_pk].reshape(cables, -1, 2).transpose(
            1, 0, 2)
        slots[:, :cables, 2] = dbeta_t.ravel()[g_pk].T
        turn = zc_before[pk] * self._sum_cables(fp)    # a shift of k > j moves the arm
        slots[:, cables + 1, 0] = self._pair_after * turn.imag
        slots[:, cables + 1, 1] = self._pair_after * -turn.real
        slots[:, cables + 1, 2] = -self._sum_cables((arm.ravel()[self._g_ref].conj() * fp).real)
        if self.params.friction_coefficient != 0.0:
            # knot friction (Eqs. 14-15): d log T of each segment by the wrap angle at each
            # guide; segments beyond chord c(k) see the change at both ends of it, chord c(k)
            # itself only the one at its foot (a pair term)
            dlog = self._dlog_template.copy()
            np.divide(ev.one_cos * ev.loads.minus_2smu * np.sign(ev.rel.imag),
                      ev.num * ev.den, out=dlog[:, :-1])
            foot = dlog.ravel()[self._g_foot]
            top = dlog.ravel()[self._g_top]
            local = np.empty((cables, m))              # each cable's load on each joint
            local[:, :2 * n].view(complex)[:] = zc_before * fk
            local[:, 2 * n:] = ev.chord_moment.ravel()[g_chord] - (ev.centre.conj() * fk).imag
            both = np.empty((cables, m))
            step = foot - top
            both[:, :2 * n] = (step[:, :, None] * dbeta_ab.reshape(cables, n, 2)).reshape(
                cables, 2 * n)
            both[:, 2 * n:] = step * dbeta_t + top
            big = self._beyond * (local.T @ both)
            coef[:, :, :cables] += (local.ravel()[self._g_rows].transpose(2, 1, 0)
                                    * foot.ravel()[g_pk].T[:, None, :])
        else:
            big = np.zeros((m, m))
        vals = coef @ slots                            # (pairs, 3, 3) load changes
        vals[self._pair_self] -= beam
        big.reshape(-1)[self._pair_index] -= vals.reshape(-1)
        return big

    # ------------------------------------------------------------------ solve
    def _loads(self, tension_a_n, tension_b_n, tip_force_n, tip_moment_nm, sliding) -> _Loads:
        cables = self._n_cables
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
            slide = tuple(float(v) for v in np.broadcast_to(np.asarray(sliding, dtype=float),
                                                            (cables,)))
        loads = _Loads(tensions, slide, complex(fz, fx), moment, self._friction(slide))
        loads.tip_force = (fx, fy, fz)
        return loads

    def _friction(self, sliding: tuple) -> tuple:
        """(s mu, -2 s mu) at full (cables, segments) shape, cached per sliding direction."""
        got = self._friction_cache.get(sliding)
        if got is None:
            smu = np.repeat(np.array(sliding)[:, None] * self.params.friction_coefficient,
                            self.n_segments, axis=1)
            got = self._friction_cache[sliding] = (smu, -2.0 * smu)
        return got

    def _predicted_residual(self, state: _State, loads: _Loads) -> np.ndarray:
        """Exact residual of ``loads`` at the state's pose (loads are linear at fixed shape)."""
        ev = state.ev
        res = ev.res
        if loads.tensions != ev.loads.tensions:
            change = np.array(loads.tensions) - ev.loads.tension_col[:, 0]
            res = res - self._local_loads(ev, (ev.segu * -change[:, None]) * ev.u)
        dforce = loads.force - ev.loads.force
        dmoment = loads.moment - ev.loads.moment
        if dforce or dmoment:
            n = self.n
            tip = np.empty(3 * n)
            np.multiply(ev.z_conj[:-1], dforce, out=tip[:2 * n].view(complex))
            tip[2 * n:] = ((ev.origin[-1] - ev.centre).conj() * dforce).imag + dmoment
            res = res - tip
        return res

    def _straight_start(self, loads: _Loads):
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
        ev = self._evaluate(x - self._limited(inverse.step(res)), loads)
        return self._iterate(ev, inverse, worst, evaluations + 1, state)

    def _start(self, initial: Shape | None, state: _State | None, loads: _Loads) -> tuple:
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

    def _iterate(self, ev: _Evaluation, inverse: _Inverse, worst: float, evaluations: int,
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
    def _extrapolated(state: _State, loads: _Loads) -> np.ndarray | None:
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
    def _path(ev: _Evaluation, inverse: _Inverse, previous: _State | None) -> tuple:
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

    def _shape(self, ev: _Evaluation, inverse: _Inverse, evaluations: int,
               previous: _State | None) -> Shape:
        n = self.n
        if inverse is None or float(np.abs(ev.x[2 * n:] - inverse.angles).max()) \
                > self.refactor_drift_rad:
            inverse = _Inverse(self._jacobian(ev), ev.x[2 * n:])
        frames = self._frame_template.copy()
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
            peak_strain=self._joints.strain(ev.beam), cable_lengths_m=ev.length.sum(axis=1),
            converged=True, iterations=evaluations, residual=ev.worst,
            solver_state=_State(self._token, ev, inverse, *self._path(ev, inverse, previous)))
