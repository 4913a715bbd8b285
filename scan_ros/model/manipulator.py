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
  i = 1 ... (n-1)/2 and mu_i in Eq. 15 is mu.
* Segment loads (Eq. 17, generalised): the load on joint j is that of everything distal to
  it: each cable's tension along the chord crossing the joint, applied on that chord's line,
  plus the external tip force (constant direction, e.g. the stiffness test's stage) and tip
  moment, all carried through the deformed chain. Eq. 17 is this load at small angles.

The equilibrium of all joints is solved together by Newton's method on the 3n pose
unknowns. The Jacobian is exact for the beams and for the tip force; the cable loads are
treated as follower loads (their moment about a joint barely depends on the shape), which
keeps Newton fast and convergent; the residual itself is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from scan_ros.model.joint import joint_equilibrium, joint_geometry, joint_strain
from scan_ros.model.parameters import ManipulatorParameters
from scan_ros.model.shape import Shape


class SolveError(RuntimeError):
    """The static solve did not converge (one-line message with the load case)."""


class ScanModel:
    """Static model of the SCAN manipulator for one parameter set (see module docs)."""

    # Tolerances: a joint is about 0.055 N m/rad, so 1e-8 N m is 2e-7 rad per joint, under
    # 0.2 um at the tip; 1e-5 N moves a link centre by well under a nanometre.
    force_tol_n = 1e-5
    moment_tol_nm = 1e-8
    newton_above = 1e4       # full Newton steps while the residual is this many tolerances
    max_iterations = 60
    max_angle_step_rad = 0.25

    def __init__(self, params: ManipulatorParameters) -> None:
        self.params = params
        self.geometry = joint_geometry(params)
        n = params.sections
        self.n = n
        knots = params.knot_disks                    # 1-based disks with a guide point
        self._knot_index = np.array(knots) - 1       # 0-based joint whose disk holds it
        lower = [0] + knots[:-1]                     # chord c spans joints lower+1 .. knots[c]
        chord_of_joint = np.zeros(n, dtype=int)
        for c, (lo, hi) in enumerate(zip(lower, knots, strict=True)):
            chord_of_joint[lo:hi] = c
        self._chord_of_joint = chord_of_joint
        self.n_segments = len(knots)
        self._sides = np.array(params.cables, dtype=float)
        lower_j = np.array(lower)                     # 0-based first joint of each chord
        last_j = np.array(knots) - 1
        # per chord: the joints it spans (first, and last when different, else -1)
        self._span_pairs = (lower_j, np.where(last_j != lower_j, last_j, -1))
        self._idx = np.arange(n)
        self._block_rows = 3 * self._idx[:, None, None] + np.arange(3)[None, :, None] \
            + np.zeros((1, 1, 3), dtype=int)
        self._upper = np.triu(np.ones((n, n)))
        self._lower = np.tril(np.ones((n, n)), k=-1)
        self._scale = np.array([1.0 / self.force_tol_n, 1.0 / self.force_tol_n,
                                1.0 / self.moment_tol_nm])
        self._straight = self.solve(0.0, 0.0)
        self._straight_inverse = self._straight.solver_state
        self.straight_cable_lengths_m = self._straight.cable_lengths_m.copy()

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self, pose: np.ndarray):
        """World (a, b) of every joint: base origins O, link centres C, cumulative angles."""
        p = self.params
        g = self.geometry
        theta = pose[:, 2]
        phi = np.cumsum(theta)
        phi_before = phi - theta
        cb, sb = np.cos(phi_before), np.sin(phi_before)
        ca, sa = np.cos(phi), np.sin(phi)
        la = g.c0[0] + pose[:, 0]
        lb = g.c0[1] + pose[:, 1]
        to_c_a = cb * la - sb * lb
        to_c_b = sb * la + cb * lb
        step_a = to_c_a + ca * g.disk_height
        step_b = to_c_b + sa * g.disk_height
        origin_a = np.concatenate(([p.base_height_m], p.base_height_m + np.cumsum(step_a)))
        origin_b = np.concatenate(([0.0], np.cumsum(step_b)))
        centre_a = origin_a[:-1] + to_c_a
        centre_b = origin_b[:-1] + to_c_b
        return origin_a, origin_b, centre_a, centre_b, phi, phi_before, (ca, sa, cb, sb)

    # ------------------------------------------------------------------ loads
    def _guide_points(self, kin, side: float):
        """World (a, b) of a cable's guide points: base exit, then its knots (mid-disk)."""
        p = self.params
        _, _, centre_a, centre_b, _, _, (ca, sa, _, _) = kin
        k = self._knot_index
        half = 0.5 * p.disk_height_m
        off = side * p.cable_radius_m
        ga = np.empty(len(k) + 1)
        gb = np.empty(len(k) + 1)
        ga[0], gb[0] = p.base_height_m, off
        ga[1:] = centre_a[k] + ca[k] * half - sa[k] * off
        gb[1:] = centre_b[k] + sa[k] * half + ca[k] * off
        return ga, gb

    def _cable_loads(self, kin, tensions: np.ndarray, sliding: np.ndarray, jac_out=None):
        """World loads of the tensioned cables on every joint's distal body.

        Returns the (n, 3) loads and the (cables, segments) tensions. With ``jac_out`` (an
        (n, n) array) adds d(moment on joint j)/d(theta_k) of the chord geometry to it.
        """
        _, _, centre_a, centre_b, *_ = kin
        load = np.zeros((self.n, 3))
        seg_t = np.zeros((len(self._sides), self.n_segments))
        mu = self.params.friction_coefficient
        c = self._chord_of_joint
        for i, side in enumerate(self._sides):
            t0 = tensions[i]
            if t0 == 0.0:
                continue
            ga, gb = self._guide_points(kin, side)
            va, vb = ga[1:] - ga[:-1], gb[1:] - gb[:-1]
            chord_len = np.hypot(va, vb)
            ua, ub = va / chord_len, vb / chord_len
            # wrap angle at each guide point but the anchor; the cable leaves the base axially
            in_a = np.concatenate(([1.0], ua[:-1]))
            in_b = np.concatenate(([0.0], ub[:-1]))
            half_psi = 0.5 * np.abs(np.arctan2(in_a * ub - in_b * ua, in_a * ua + in_b * ub))
            c_h, s_h = np.cos(half_psi), np.sin(half_psi)
            smu = sliding[i] * mu
            seg = t0 * np.cumprod((c_h - smu * s_h) / (c_h + smu * s_h))
            seg_t[i] = seg
            tj = seg[c]
            fa = -tj * ua[c]
            fb = -tj * ub[c]
            # moment about each link centre of the chord force (its line passes the chord's top)
            xa = ga[c + 1] - centre_a
            xb = gb[c + 1] - centre_b
            load[:, 0] += fa
            load[:, 1] += fb
            load[:, 2] += xa * fb - xb * fa
            if jac_out is not None:
                self._cable_jacobian(kin, ga, gb, tj, ua, ub, fa, fb, jac_out)
                signed = np.sign(in_a * ub - in_b * ua)
                dlogf = (-(s_h + smu * c_h) / (c_h - smu * s_h)
                         + (s_h - smu * c_h) / (c_h + smu * s_h)) * 0.5
                self._tension_jacobian(kin, ga, gb, va, vb, chord_len, signed, dlogf,
                                       fa, fb, xa * fb - xb * fa, jac_out)
        return load, seg_t

    def _cable_jacobian(self, kin, ga, gb, tj, ua, ub, fa, fb, jac3) -> None:
        """Add d(local cable load on joint j)/d(pose of joint k) to ``jac3`` (n, 3, n, 3).

        Only the joints k a chord spans change it: turning or shifting a joint upstream of
        the span moves the chord, the link centre and joint j's frame together. A shift or
        turn of joint k moves the chord's top G_hi (and C_j when k < j; C_j also moves
        with joint j's own shift); turning k < j also turns joint j's frame. The tension's own
        change through the knot angles is left out (it is of order mu).
        """
        _, _, centre_a, centre_b, _, _, (_, _, cb, sb) = kin
        c = self._chord_of_joint
        j = self._idx
        hi_a, hi_b = ga[c + 1], gb[c + 1]
        va, vb = hi_a - ga[c], hi_b - gb[c]
        length = np.hypot(va, vb)
        uja, ujb = ua[c], ub[c]
        # force on joint j in its frame (rotated by -phi_{j-1})
        floc_a = cb * fa + sb * fb
        floc_b = -sb * fa + cb * fb
        for k in self._span_pairs:
            kk = k[c]
            valid = kk >= 0
            kk = np.where(valid, kk, 0)
            # motion of G_hi and C_j for the three DOF of joint k: (da, db, theta)
            move_a = np.stack([cb[kk], -sb[kk], -(hi_b - centre_b[kk])])
            move_b = np.stack([sb[kk], cb[kk], hi_a - centre_a[kk]])
            before = kk < j
            same = kk == j
            cm_a = np.stack([np.where(before | same, cb[kk], 0.0),
                             np.where(before | same, -sb[kk], 0.0),
                             np.where(before, -(centre_b - centre_b[kk]), 0.0)])
            cm_b = np.stack([np.where(before | same, sb[kk], 0.0),
                             np.where(before | same, cb[kk], 0.0),
                             np.where(before, centre_a - centre_a[kk], 0.0)])
            along = uja * move_a + ujb * move_b
            dfa = -tj * (move_a - uja * along) / length
            dfb = -tj * (move_b - ujb * along) / length
            dmom = ((move_a - cm_a) * fb - (move_b - cm_b) * fa
                    + (hi_a - centre_a) * dfb - (hi_b - centre_b) * dfa)
            dloc_a = cb * dfa + sb * dfb
            dloc_b = -sb * dfa + cb * dfb
            dloc_a[2] += np.where(before, floc_b, 0.0)
            dloc_b[2] -= np.where(before, floc_a, 0.0)
            block = np.stack([dloc_a, dloc_b, dmom])   # (row, dof, joint j)
            jac3[j[valid], :, kk[valid], :] += block[:, :, valid].transpose(2, 0, 1)

    def _tension_jacobian(self, kin, ga, gb, va, vb, chord_len, signed, dlogf, fa, fb, mom,
                          jac3) -> None:
        """Add how the knot friction changes the tension when a joint moves (Eqs. 14-15).

        Moving joint k changes the direction of the chord spanning it (beta*) and turns the
        chords beyond it rigidly, so only the wrap angles at that chord's two ends change:
        psi(c*) by d beta*, psi(c*+1) by d theta - d beta*. Every segment from c* on scales
        its tension, and with it its load, by d log T.
        """
        _, _, centre_a, centre_b, _, _, (_, _, cb, sb) = kin
        n = self.n
        cstar = self._chord_of_joint                      # (n,) chord spanning joint k
        hi_a, hi_b = ga[cstar + 1], gb[cstar + 1]
        # motion of that chord's top for the DOF (da, db, theta) of joint k: (3, n)
        move_a = np.stack([cb, -sb, -(hi_b - centre_b)])
        move_b = np.stack([sb, cb, hi_a - centre_a])
        dbeta = (va[cstar] * move_b - vb[cstar] * move_a) / chord_len[cstar] ** 2
        rigid = np.zeros((3, 1))
        rigid[2] = 1.0
        n_guides = len(dlogf)
        first = signed[cstar] * dlogf[cstar] * dbeta                       # psi(c*)
        nxt = np.minimum(cstar + 1, n_guides - 1)
        has_next = (cstar + 1) < n_guides
        second = np.where(has_next, signed[nxt] * dlogf[nxt], 0.0) * (rigid - dbeta)
        cj = self._chord_of_joint
        # d log T of the segment loading joint j, for each (j, dof, k)
        mask1 = (cj[:, None] >= cstar[None, :]).astype(float)
        mask2 = (cj[:, None] >= cstar[None, :] + 1).astype(float)
        dlog = mask1[:, None, :] * first[None] + mask2[:, None, :] * second[None]  # (j, 3, k)
        cbj, sbj = cb, sb
        local = np.stack([cbj * fa + sbj * fb, -sbj * fa + cbj * fb], axis=1)  # (n, 2)
        jac3[:, 0, :, :] += local[:, 0, None, None] * dlog.transpose(0, 2, 1)
        jac3[:, 1, :, :] += local[:, 1, None, None] * dlog.transpose(0, 2, 1)
        jac3[:, 2, :, :] += mom[:, None, None] * dlog.transpose(0, 2, 1)
        del n

    def _tip_loads(self, kin, force_ab: np.ndarray, moment: float):
        origin_a, origin_b, centre_a, centre_b, *_ = kin
        load = np.empty((self.n, 3))
        load[:, 0] = force_ab[0]
        load[:, 1] = force_ab[1]
        load[:, 2] = ((origin_a[-1] - centre_a) * force_ab[1]
                      - (origin_b[-1] - centre_b) * force_ab[0] + moment)
        return load

    def _tip_jacobian(self, kin, force_ab: np.ndarray, big: np.ndarray) -> None:
        """Subtract the tip force's dependence on every joint angle from ``big``.

        Turning joint k swings the tip about C_k: the moment about C_j changes by
        -(tip - C_k).F for k >= j, and by -(tip - C_j).F for k < j, where joint j's own frame
        turns too, so the force also turns by -theta_k in it.
        """
        n = self.n
        idx = self._idx
        origin_a, origin_b, centre_a, centre_b, *_ = kin
        dmom = -((origin_a[-1] - centre_a) * force_ab[0] + (origin_b[-1] - centre_b) * force_ab[1])
        rows_m = 3 * idx[:, None] + 2
        cols_t = 3 * idx[None, :] + 2
        big[rows_m, cols_t] -= self._upper * dmom[None, :] + self._lower * dmom[:, None]
        cb, sb = kin[6][2], kin[6][3]
        tfa = cb * force_ab[0] + sb * force_ab[1]
        tfb = -sb * force_ab[0] + cb * force_ab[1]
        big[3 * idx[:, None], cols_t] -= self._lower * tfb[:, None]
        big[3 * idx[:, None] + 1, cols_t] += self._lower * tfa[:, None]
        del n

    # ------------------------------------------------------------------ solve
    def _residual(self, pose, tensions, slide, force_ab, moment, jacobian: bool):
        kin = self._kinematics(pose)
        n = self.n
        cable_jac = np.zeros((n, 3, n, 3)) if jacobian else None
        world, seg_t = self._cable_loads(kin, tensions, slide, cable_jac)
        if force_ab[0] != 0.0 or force_ab[1] != 0.0 or moment != 0.0:
            world += self._tip_loads(kin, force_ab, moment)
        cb, sb = kin[6][2], kin[6][3]
        local = np.empty_like(world)
        local[:, 0] = cb * world[:, 0] + sb * world[:, 1]
        local[:, 1] = -sb * world[:, 0] + cb * world[:, 1]
        local[:, 2] = world[:, 2]
        res, jac, state = joint_equilibrium(self.geometry, pose, local, jacobian=jacobian)
        big = None
        if jacobian:
            big = np.zeros((3 * n, 3 * n))
            rows = self._block_rows
            big[rows, rows.transpose(0, 2, 1)] = jac
            big -= cable_jac.reshape(3 * n, 3 * n)
            if force_ab[0] != 0.0 or force_ab[1] != 0.0:
                self._tip_jacobian(kin, force_ab, big)
        return kin, res, state, seg_t, big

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
        tensions = np.array([tension_a_n, tension_b_n][:len(self._sides)], dtype=float)
        if np.any(~np.isfinite(tensions)) or np.any(tensions < 0):
            raise SolveError(f'cable tensions must be finite and >= 0 N, got {tensions.tolist()}')
        force = np.asarray(tip_force_n, dtype=float)
        if force.shape != (3,) or not np.all(np.isfinite(force)) \
                or not math.isfinite(tip_moment_nm):
            raise SolveError('tip force must be three finite numbers and the moment finite')
        force_ab = np.array([force[2], force[0]])
        slide = np.broadcast_to(np.asarray(sliding, dtype=float), (len(self._sides),))
        n = self.n
        inverse = None
        if initial is not None and initial.joint_angles_rad.shape == (n,):
            pose = np.column_stack([initial.joint_offsets_m[:, 1], initial.joint_offsets_m[:, 0],
                                    initial.joint_angles_rad])
            inverse = initial.solver_state
        else:
            pose = np.zeros((n, 3))
            inverse = getattr(self, '_straight_inverse', None)
        worst = math.inf
        fresh = False          # inverse computed at the current pose
        previous = math.inf
        last_res = last_step = None
        for iteration in range(1, self.max_iterations + 1):
            want_jac = inverse is None or (iteration > 1 and worst > self.newton_above)
            kin, res, state, seg_t, big = self._residual(
                pose, tensions, slide, force_ab, tip_moment_nm, jacobian=want_jac)
            flat = res.reshape(-1)
            worst = float(np.max(np.abs(res) * self._scale))
            if not math.isfinite(worst):
                break
            if worst <= 1.0:
                return self._shape(pose, kin, seg_t, state, iteration, worst, inverse)
            if big is None and last_res is not None and not fresh:
                # Broyden's update keeps the stored inverse Jacobian in step with the shape
                dy = flat - last_res
                h_dy = inverse @ dy
                denom = float(last_step @ h_dy)
                if denom != 0.0:
                    inverse = inverse + np.outer(last_step - h_dy, last_step @ inverse) / denom
            if big is None and worst > 0.05 * (previous if iteration > 1 else math.inf):
                kin, res, state, seg_t, big = self._residual(
                    pose, tensions, slide, force_ab, tip_moment_nm, jacobian=True)
            if big is not None:
                inverse = np.linalg.inv(big)
            fresh = big is not None
            previous = worst
            step = -(inverse @ flat)
            biggest = np.max(np.abs(step[2::3]))
            if biggest > self.max_angle_step_rad:
                step *= self.max_angle_step_rad / biggest
            pose = pose + step.reshape(n, 3)
            last_res, last_step = flat, step
        raise SolveError(
            f'static solve did not converge (tension a {tensions[0]:.3g} N'
            + (f', b {tensions[1]:.3g} N' if len(tensions) > 1 else '')
            + f', tip force {force.tolist()} N, residual {worst:.3g} x tolerance)')

    def _shape(self, pose, kin, seg_t, state, iterations, worst, inverse) -> Shape:
        origin_a, origin_b, _, _, phi, _, _ = kin
        n = self.n
        lengths = np.empty(len(self._sides))
        for i, side in enumerate(self._sides):
            ga, gb = self._guide_points(kin, side)
            lengths[i] = np.hypot(np.diff(ga), np.diff(gb)).sum()
        frames = np.zeros((n + 1, 4, 4))
        angles = np.concatenate(([0.0], phi))
        c, s = np.cos(angles), np.sin(angles)
        # rotation about +y by phi: z -> (sin phi, 0, cos phi)
        frames[:, 0, 0] = c
        frames[:, 0, 2] = s
        frames[:, 1, 1] = 1.0
        frames[:, 2, 0] = -s
        frames[:, 2, 2] = c
        frames[:, 0, 3] = origin_b
        frames[:, 2, 3] = origin_a
        frames[:, 3, 3] = 1.0
        return Shape(
            joint_angles_rad=pose[:, 2].copy(),
            joint_offsets_m=np.column_stack([pose[:, 1], pose[:, 0]]),
            frames=frames, segment_tensions_n=seg_t,
            peak_strain=joint_strain(self.geometry, state), cable_lengths_m=lengths,
            converged=True, iterations=iterations, residual=worst, solver_state=inverse)
