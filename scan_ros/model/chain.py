"""The equations of the whole manipulator (see :mod:`scan_ros.model.manipulator`), fast.

:class:`Chain` evaluates the residual of the equilibrium of all joints (beam loads minus
external loads, each joint in its base frame) and its exact Jacobian for one parameter set.
The unknowns are ordered x = (da_0, db_0, ..., da_{n-1}, db_{n-1}, theta_0, ...,
theta_{n-1}), so that the link shifts are one complex array and the angles one slice, and the
residual comes in the same order (force a, b per joint, then the moments). Planar vectors are
complex numbers a + i b (a axial, b lateral): turning by phi is a product with e^(i phi).

At this size (19 joints, 10 chords per cable) a numpy call costs more than its arithmetic,
so everything is laid out for few, same-shaped operations: both cables at once as
(cables, ...) arrays, gathers through precomputed flat indices, constants at full shape.
"""

from __future__ import annotations

import numpy as np

from scan_ros.model.joint import JointBatch, JointGeometry
from scan_ros.model.parameters import ManipulatorParameters


class Loads:
    """One load case in the solver's form (plain tuples for the bookkeeping, arrays for the
    evaluation)."""

    __slots__ = ('tensions', 'sliding', 'force', 'moment', 'vector', 'tension_col',
                 'pull_col', 'smu_full', 'minus_2smu', 'tip_force')

    def __init__(self, tensions: tuple, sliding: tuple, force: complex, moment: float,
                 friction: tuple, tip_force: tuple | None = None) -> None:
        self.tensions = tensions        # (cables,) [N]
        self.sliding = sliding          # (cables,) +1 pulled, -1 released
        self.force = force              # tip force, axial + i lateral (scan_base z + i x)
        self.moment = moment            # tip moment about +y
        self.vector = (*tensions, force.real, force.imag, moment)
        self.tension_col = np.array(tensions)[:, None]
        self.pull_col = -self.tension_col              # the chord pulls toward the base
        self.smu_full, self.minus_2smu = friction   # (cables, segments) s mu and -2 s mu
        # (fx, fy, fz) as given, for messages (the planar model carries fy rigidly)
        self.tip_force = tip_force or (force.imag, 0.0, force.real)

    def scaled(self, factor: float) -> Loads:
        """The same load case with tensions and tip load times ``factor``."""
        return Loads(tuple(t * factor for t in self.tensions), self.sliding,
                     self.force * factor, self.moment * factor,
                     (self.smu_full, self.minus_2smu), self.tip_force)

    def tip_moment(self, tip: complex) -> float:
        """Moment of the tip load about the origin."""
        return (tip.conjugate() * self.force).imag + self.moment


class Evaluation:
    """Residual at one pose plus the intermediates the Jacobian and the output reuse."""

    __slots__ = ('x', 'loads', 'res', 'worst', 'z', 'z_conj', 'origin', 'centre', 'guides',
                 'length', 'u', 'u_conj', 'rel', 'one_cos', 'num', 'den', 'segu',
                 'chord_force', 'chord_moment', 'beam')


class Chain:
    """Residual and Jacobian of the manipulator's equilibrium for one parameter set."""

    def __init__(self, params: ManipulatorParameters, geometry: JointGeometry,
                 force_tol_n: float, moment_tol_nm: float) -> None:
        self.params = params
        n = self.n = params.sections
        self._joints = JointBatch(geometry, n)
        # residual scale: a residual entry over its tolerance
        self.scale = np.concatenate([np.full(2 * n, 1.0 / force_tol_n),
                                     np.full(n, 1.0 / moment_tol_nm)])
        self._setup_kinematics(params)
        self._setup_cables(params)
        self._setup_jacobian()

    def _setup_kinematics(self, p: ManipulatorParameters) -> None:
        """Constants of the solver's layout x = (da_0, db_0, ..., da_n-1, db_n-1, theta...)."""
        n = self.n
        # position in x (and in the residual) of (joint, component a / b / theta)
        j = np.arange(n)
        self.index = np.stack([2 * j, 2 * j + 1, 2 * n + j], axis=1)
        self._phi = np.zeros((n + 1, 3 * n))               # phi_j = theta_0 + ... + theta_j
        self._phi[1:, 2 * n:] = np.tril(np.ones((n, n)))
        self._origins = np.tril(np.ones((n + 1, n)), k=-1)   # origins = sums of the steps
        self._origin0 = np.zeros((n + 1, 2))
        self._origin0[:, 0] = p.base_height_m
        self._hb = np.full(n, p.backbone_height_m + 0j)
        self._hd = np.full(n, p.disk_height_m + 0j)
        frame = np.zeros((n + 1, 16))
        frame[:, 5] = frame[:, 15] = 1.0
        self.frame_template = frame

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
        cables = self.n_cables = len(self._sides)
        knot = np.array(knots) - 1                     # 0-based joint whose disk holds it
        self._knot_joint = np.tile(knot, (cables, 1))
        self._knot_frame = self._knot_joint + 1
        off = self._sides * p.cable_radius_m
        self._guide_offset = np.repeat((0.5 * p.disk_height_m + 1j * off)[:, None], s, axis=1)
        guides = np.empty((cables, s + 1), dtype=complex)
        guides[:, 0] = p.base_height_m + 1j * off      # the cable's exit from the base
        self._guide_template = guides
        directions = np.empty((cables, s + 1), dtype=complex)
        directions[:, 0] = 1.0
        self._direction_template = directions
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
        # slots: d beta per cable, frame turn, arm, tension at the chord foot per cable
        coef = np.zeros((pairs, 3, 2 * cables + 2))
        coef[:, 2, cables + 1] = 1.0
        self._coef_template = coef
        slots = np.zeros((pairs, 2 * cables + 2, 3))
        slots[:, cables, 2] = -before
        self._slot_template = slots
        self._dlog_template = np.zeros((cables, s + 1))   # no wrap beyond the anchor

    def _setup_jacobian(self) -> None:
        n = self.n
        m = 3 * n
        index = self.index
        self._diag_index = (index[:, :, None] * m + index[:, None, :]).ravel()
        pj, pk = self._pair_j, self._pair_k
        self._pair_index = (index[pj][:, :, None] * m + index[pk][:, None, :]).ravel()
        c = self._chord_of_joint
        # flat gather indices (fancy indexing along axis 1 is slow and not C-ordered)
        cab = np.arange(self.n_cables)[:, None]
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

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x: np.ndarray, loads: Loads) -> Evaluation:
        """Residual (beam loads minus external loads, each joint in its base frame) at x."""
        n = self.n
        ev = Evaluation()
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
        origin = (self._origins @ step.view(float).reshape(n, 2) + self._origin0).view(complex)
        origin = origin.reshape(-1)
        centre = origin[:-1] + to_centre
        # cables: guide points (base exit, then a knot mid-disk), chords, wrap angles
        guides = self._guide_template.copy()
        np.add(centre[self._knot_joint], z[self._knot_frame] * self._guide_offset,
               out=guides[:, 1:])
        chord = guides[:, 1:] - guides[:, :-1]
        length = np.abs(chord)
        directions = self._direction_template.copy()  # the cable leaves the base axially
        u = directions[:, 1:]
        np.divide(chord, length, out=u)
        u_conj = directions.conj()
        rel = u * u_conj[:, :-1]                      # e^(i psi) at each guide but the anchor
        u_conj = u_conj[:, 1:]
        one_cos = rel.real + 1.0
        mu_sin = np.abs(rel.imag) * loads.smu_full
        num = one_cos - mu_sin
        den = one_cos + mu_sin
        segu = np.multiply.accumulate(num / den, axis=1)   # tension per newton at the base
        chord_force = (segu * loads.pull_col) * u          # on everything distal of the chord
        chord_moment = (guides[:, 1:].conj() * chord_force).imag   # about the origin
        c = self._chord_of_joint
        force = self.sum_cables(chord_force)[c]
        if loads.force:
            force += loads.force
        external = np.empty(3 * n)
        moment = self.sum_cables(chord_moment)[c]
        if loads.force or loads.moment:
            moment += loads.tip_moment(origin[-1])
        np.subtract(moment, (centre.conj() * force).imag, out=external[2 * n:])
        np.multiply(z_conj[:-1], force, out=external[:2 * n].view(complex))
        res = np.empty(3 * n)
        beam = self._joints.evaluate(shift, z[1:] * z_conj[:-1], theta, res)
        res -= external
        ev.res = res
        ev.worst = float((np.abs(res) * self.scale).max())
        ev.z, ev.z_conj, ev.origin, ev.centre = z, z_conj, origin, centre
        ev.guides, ev.length, ev.u, ev.u_conj, ev.rel = guides, length, u, u_conj, rel
        ev.one_cos, ev.num, ev.den, ev.segu = one_cos, num, den, segu
        ev.chord_force, ev.chord_moment, ev.beam = chord_force, chord_moment, beam
        return ev

    def sum_cables(self, a: np.ndarray) -> np.ndarray:
        return a[0] + a[1] if self.n_cables == 2 else a[0].copy()

    def local_loads(self, ev: Evaluation, chord_force: np.ndarray) -> np.ndarray:
        """(3n,) joint loads in the solver's order of chord forces (cables, segments)."""
        n = self.n
        c = self._chord_of_joint
        moment = (ev.guides[:, 1:].conj() * chord_force).imag
        force = self.sum_cables(chord_force)[c]
        out = np.empty(3 * n)
        np.multiply(ev.z_conj[:-1], force, out=out[:2 * n].view(complex))
        np.subtract(self.sum_cables(moment)[c], (ev.centre.conj() * force).imag,
                    out=out[2 * n:])
        return out

    def jacobian(self, ev: Evaluation) -> np.ndarray:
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

    def _cable_jacobian(self, ev: Evaluation, beam: np.ndarray) -> np.ndarray:
        """Beam blocks plus the cables' terms (see :meth:`_jacobian`); arrays (cables, ...)."""
        n = self.n
        m = 3 * n
        cables = self.n_cables
        zc_before = ev.z_conj[:-1]
        # d(direction of the chord crossing joint k)/d(da_k, db_k, theta_k): (a, b) as the
        # float view of i u / |chord| . conj(z_{k-1}), theta from the chord top's arm
        arm = ev.guides.ravel()[self._g_top] - ev.centre              # chord top - C_k
        g_chord = self._g_chord
        u_len = (ev.u / ev.length).ravel()[g_chord]
        izc = 1j * zc_before
        dbeta_ab = (u_len * izc).view(float)                           # (cables, 2n)
        dbeta_t = (u_len.conj() * arm).real
        fk = ev.chord_force.ravel()[g_chord]                           # on joint k's chord
        # pairs (j, k) of one chord: the load on j changes as a bilinear form of coefficients
        # (pairs, 3 loads, slots) and slots (pairs, slots, 3 dofs); slots per cable: d beta_k;
        # then joint j's frame turning with k < j, the arm moving with k; then, with
        # friction, per cable the tension change at the foot of the chord
        pj, pk, g_pk = self._pair_j, self._pair_k, self._g_pk
        fp = fk.ravel()[self._g_pj]
        iloc = izc[pj] * fp                            # i (cable force in joint j's frame)
        coef = self._coef_template.copy()
        coef[:, :2, :cables] = iloc.view(float).reshape(cables, -1, 2).transpose(1, 2, 0)
        coef[:, 2, :cables] = (arm.ravel()[self._g_pj].conj() * fp).real.T
        coef[:, :2, cables] = self.sum_cables(iloc).view(float).reshape(-1, 2)
        slots = self._slot_template.copy()
        slots[:, :cables, :2] = dbeta_ab.reshape(-1, 2)[g_pk].reshape(cables, -1, 2).transpose(
            1, 0, 2)
        slots[:, :cables, 2] = dbeta_t.ravel()[g_pk].T
        turn = zc_before[pk] * self.sum_cables(fp)    # a shift of k > j moves the arm
        slots[:, cables + 1, 0] = self._pair_after * turn.imag
        slots[:, cables + 1, 1] = self._pair_after * -turn.real
        slots[:, cables + 1, 2] = -self.sum_cables((arm.ravel()[self._g_ref].conj() * fp).real)
        if self.params.friction_coefficient != 0.0:
            # knot friction (Eqs. 14-15): d log T of each segment by the wrap angle at each
            # guide; segments beyond chord c(k) see the change at both ends of it (dense),
            # chord c(k) itself only the one at its foot (pair slots)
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
            at_foot = foot.ravel()[g_pk]
            coef[:, :, cables + 2:] = local.ravel()[self._g_rows].transpose(2, 1, 0)
            slots[:, cables + 2:] = slots[:, :cables] * at_foot.T[:, :, None]
        else:
            big = np.zeros((m, m))
        vals = coef @ slots                            # (pairs, 3, 3) load changes
        vals[self._pair_self] -= beam
        big.reshape(-1)[self._pair_index] -= vals.reshape(-1)
        return big

    def friction(self, sliding: tuple) -> tuple:
        """(s mu, -2 s mu) at full (cables, segments) shape, cached per sliding direction."""
        got = self._friction_cache.get(sliding)
        if got is None:
            if len(self._friction_cache) > 16:          # sliding is normally +-1 per cable
                self._friction_cache.clear()
            smu = np.repeat(np.array(sliding)[:, None] * self.params.friction_coefficient,
                            self.n_segments, axis=1)
            got = self._friction_cache[sliding] = (smu, -2.0 * smu)
        return got

    def strain(self, beam) -> np.ndarray:
        """Peak beam strain per joint (n,) of an evaluation's beams (``Evaluation.beam``)."""
        return self._joints.strain(beam)
