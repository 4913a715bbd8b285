"""One joint: a planar cross-axis flexural pivot (CAFP) of two BCM beams (paper Eqs. 5-10).

Planar coordinates of a joint are (a, b): a along the joint's axis (the manipulator's z),
b lateral (the manipulator's x, the bending direction of cable a); angles are positive
from a toward b. The bottom link is fixed; the output link is rigid, its reference point C
is the centre of the disk's lower face, at C0 = (h_b, 0) when undeformed. The unknowns are
the output link's pose: C's displacement (da, db) and its rotation theta (Eq. 7:
both beam tips rotate with the link, alpha_1 = alpha_2 = theta).

The paper's Eqs. 5, 6, 8 and 10 are written with beam frames whose signs are inconsistent
(Eq. 6 as printed returns -F, and Eq. 5's "+m1 - m2" contradicts Eq. 7). This module
therefore derives the same equations directly from the geometry (docs/model.md):

* geometric constraints (Eqs. 8-10): beam k runs from its base B_k along the unit vector
  e_k; its tip is attached to the link at A_k = C + R(theta) (A_k0 - C0). The tip's
  displacement in the beam's own frame gives (dx_k, dy_k) of Eq. 9. For Table I the upper
  end offsets equal w_i, so the printed Eq. 8/10 hold numerically; the general form is used.
* equilibrium (Eqs. 5-6, corrected): the beams' tip loads (P e_k + F n_k, M_k) balance the
  external load (W_a, W_b, W_M) applied at C, moments taken about C.

Section inertia: paper Eq. 11 averaged over the beam ("elliptical") or d t^3/12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scan_ros.model.beam import (
    PC,
    QC,
    UC,
    VC,
    G,
    bcm_loads,
    elliptical_inertia,
    peak_bending_strain,
    rectangular_inertia,
)
from scan_ros.model.parameters import ManipulatorParameters


@dataclass(frozen=True)
class JointGeometry:
    """The two beams of a joint, as arrays over the beam index (shape (2,) or (2, 2))."""

    base: np.ndarray         # (2, 2) beam base points B_k in (a, b)
    axis: np.ndarray         # (2, 2) unit vectors e_k
    normal: np.ndarray       # (2, 2) n_k = e_k rotated +90 deg
    length: np.ndarray       # (2,) L_k
    attach: np.ndarray       # (2, 2) tip attachment relative to C, undeformed
    bending_stiffness: np.ndarray  # (2,) EI_k times pivots_per_joint [N m^2]
    axial_stiffness: np.ndarray    # (2,) E A_k times pivots_per_joint [N]
    inv_d: np.ndarray        # (2,) t^2 / (12 L^2) (BCM)
    t_over_l: np.ndarray     # (2,) thickness / length (strain)
    c0: np.ndarray           # (2,) undeformed C = (h_b, 0)
    disk_height: float

    def __post_init__(self) -> None:
        # constants of joint_equilibrium, precomputed once (the solve is speed-critical)
        length = self.length
        sf = self.bending_stiffness / length ** 2
        derived = {
            'c0_minus_base_a': self.c0[0] - self.base[:, 0],
            'c0_minus_base_b': self.c0[1] - self.base[:, 1],
            'ea_l': self.axis[:, 0] / length, 'eb_l': self.axis[:, 1] / length,
            'na_l': self.normal[:, 0] / length, 'nb_l': self.normal[:, 1] / length,
            'sf': sf, 'sm': self.bending_stiffness / length,
            'sf_ea': sf * self.axis[:, 0], 'sf_eb': sf * self.axis[:, 1],
            'sf_na': sf * self.normal[:, 0], 'sf_nb': sf * self.normal[:, 1],
        }
        for key, value in derived.items():
            object.__setattr__(self, key, value)


def beam_inertias(p: ManipulatorParameters) -> np.ndarray:
    """Second moment of area of each tube's beam [m^4] with the chosen section model."""
    out = []
    for tube in p.tubes:
        tilt = tube.tilt_rad if p.design == 'scan' else 0.0
        if p.section_inertia == 'elliptical':
            height = p.backbone_height_m
            out.append(elliptical_inertia(tube.outer_radius_m, tube.inner_radius_m,
                                          tube.beam_thickness_m, tilt, height))
        else:
            out.append(rectangular_inertia(tube.beam_thickness_m, tube.beam_depth_m))
    return np.array(out)


def joint_geometry(p: ManipulatorParameters) -> JointGeometry:
    """Beam layout of one joint for the ``scan`` or the ``rectangular`` design."""
    inertia = beam_inertias(p)
    e_mod = p.youngs_modulus_pa
    h_b = p.backbone_height_m
    bases, axes, lengths = [], [], []
    for k, tube in enumerate(p.tubes):
        if p.design == 'scan':
            side = -1.0 if k == 0 else 1.0   # beam 1 starts at -w1, beam 2 at +w2 (Fig. 3b)
            bases.append((0.0, side * tube.beam_offset_m))
            axes.append((math.cos(tube.tilt_rad), -side * math.sin(tube.tilt_rad)))
            lengths.append(tube.beam_length_m)
        else:  # straight beams of the same section spanning the backbone (traditional notch)
            bases.append((0.0, 0.0))
            axes.append((1.0, 0.0))
            lengths.append(h_b)
    base = np.array(bases)
    axis = np.array(axes)
    length = np.array(lengths)
    normal = np.stack([-axis[:, 1], axis[:, 0]], axis=1)
    c0 = np.array([h_b, 0.0])
    attach = base + length[:, None] * axis - c0
    thickness = np.array([t.beam_thickness_m for t in p.tubes])
    area = np.array([t.beam_thickness_m * t.beam_depth_m for t in p.tubes])
    n_par = float(p.pivots_per_joint)
    return JointGeometry(
        base=base, axis=axis, normal=normal, length=length, attach=attach,
        bending_stiffness=n_par * e_mod * inertia, axial_stiffness=n_par * e_mod * area,
        inv_d=thickness ** 2 / (12.0 * length ** 2), t_over_l=thickness / length, c0=c0,
        disk_height=p.disk_height_m)


def crossing_fractions(g: JointGeometry) -> np.ndarray:
    """Where the two beams cross, as the fraction of each beam's length from its base."""
    d = g.base[1] - g.base[0]
    mat = np.array([g.axis[0], -g.axis[1]]).T
    s = np.linalg.solve(mat, d)
    return s / g.length


def closed_form_stiffness(g: JointGeometry) -> float:
    """Small-deflection rotational stiffness [N m/rad] of the joint.

    A beam whose moving end turns rigidly about a point a fraction (1 - u) of its length
    from its base stores k = (EI/L)(12u^2 - 12u + 4); beams crossing at mid-length give
    k = EI/L each, so a symmetric CAFP has 2EI/L. Returns the sum over the beams.
    """
    if np.allclose(g.axis[0], g.axis[1]):  # parallel straight beams: pure bending, k = EI/L
        return float(np.sum(g.bending_stiffness / g.length))
    u = crossing_fractions(g)  # the factor is symmetric in u and 1 - u
    factor = 12 * u ** 2 - 12 * u + 4
    return float(np.sum(g.bending_stiffness / g.length * factor))


def joint_equilibrium(g: JointGeometry, pose: np.ndarray, load: np.ndarray,
                      jacobian: bool = True):
    """Residual and Jacobian of the joint equilibrium for many joints at once.

    ``pose``: (J, 3) = (da, db, theta); ``load``: (J, 3) external (W_a, W_b, W_M) at C in the
    joint's base frame. Returns the residual (J, 3) = beam loads minus external load, its
    Jacobian d residual / d pose (J, 3, 3) (None unless ``jacobian``), and the beam tip
    states (dy, alpha, P) for the strain.
    """
    theta = pose[:, 2:3]
    c = np.cos(theta)
    s = np.sin(theta)
    at_a, at_b = g.attach[:, 0], g.attach[:, 1]
    # attachment vectors turned with the link: rho (J, 2 beams)
    rho_a = c * at_a - s * at_b
    rho_b = s * at_a + c * at_b
    da = rho_a + (pose[:, 0:1] + g.c0_minus_base_a)
    db = rho_b + (pose[:, 1:2] + g.c0_minus_base_b)
    ea, eb, na, nb = g.ea_l, g.eb_l, g.na_l, g.nb_l     # unit vectors divided by L
    dx = ea * da + eb * db - 1.0
    dy = na * da + nb * db
    p, f, m, bj = bcm_loads(dx, dy, theta, g.inv_d, derivatives=jacobian)
    fa = g.sf_ea * p + g.sf_na * f
    fb = g.sf_eb * p + g.sf_nb * f
    mom = g.sm * m + rho_a * fb - rho_b * fa
    res = np.empty((pose.shape[0], 3))
    res[:, 0] = fa[:, 0] + fa[:, 1]
    res[:, 1] = fb[:, 0] + fb[:, 1]
    res[:, 2] = mom[:, 0] + mom[:, 1]
    res -= load
    state = (dy, theta, p * g.sf)
    if not jacobian:
        return res, None, state
    # kinematic derivatives: d(dx, dy)/d(da, db) are the constants ea, eb, na, nb;
    # d(dx, dy)/dtheta through the turning attachment, perp(rho) = (-rho_b, rho_a).
    # The three pose columns are stacked on a leading axis and done at once.
    n = pose.shape[0]
    kx = np.empty((3, n, 2))
    ky = np.empty((3, n, 2))
    kx[0], kx[1], kx[2] = ea, eb, eb * rho_a - ea * rho_b
    ky[0], ky[1], ky[2] = na, nb, nb * rho_a - na * rho_b
    (p_x, p_y, p_a), (f_x, f_y, f_a), (m_x, m_y, m_a) = bj
    dp = p_x * kx + p_y * ky
    df = f_x * kx + f_y * ky
    dm = m_x * kx + m_y * ky
    dp[2] += p_a
    df[2] += f_a
    dm[2] += m_a
    dfa = g.sf_ea * dp + g.sf_na * df
    dfb = g.sf_eb * dp + g.sf_nb * df
    dmo = g.sm * dm + rho_a * dfb - rho_b * dfa
    dmo[2] -= rho_a * fa + rho_b * fb
    jac = np.empty((n, 3, 3))
    jac[:, 0, :] = dfa.sum(axis=2).T
    jac[:, 1, :] = dfb.sum(axis=2).T
    jac[:, 2, :] = dmo.sum(axis=2).T
    return res, jac, state


def joint_strain(g: JointGeometry, state) -> np.ndarray:
    """Peak strain per joint (J,): bending from the beam shape plus axial P/(EA)."""
    dy, alpha, axial = state
    bending = peak_bending_strain(dy, alpha, g.t_over_l)
    return (bending + np.abs(axial) / g.axial_stiffness).max(axis=1)


def solve_joint(g: JointGeometry, load: np.ndarray, initial: np.ndarray | None = None,
                tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
    """Pose (da, db, theta) of joints under external loads (J, 3) by Newton's method."""
    load = np.atleast_2d(np.asarray(load, dtype=float))
    pose = np.zeros_like(load) if initial is None else np.array(initial, dtype=float, ndmin=2)
    for _ in range(max_iter):
        res, jac, _ = joint_equilibrium(g, pose, load)
        step = np.linalg.solve(jac, -res[..., None])[..., 0]
        pose = pose + step
        if np.max(np.abs(step)) < tol:
            break
    return pose




class JointBatch:
    """:func:`joint_equilibrium` of the manipulator's n identical joints, fused for the solver.

    The same equations (BCM Eqs. 1-2 per beam, the link's equilibrium about C), written for
    the whole chain at once so that each step is one numpy operation on same-shaped arrays
    or one tiny matrix product: at this size numpy's per-call cost, not arithmetic, is what
    a solve spends its time on (and larger sparse matrix products are memory-bound).
    The beams are laid out flat, element e = 2 j + k for beam k of joint j. The solver's
    unknowns are ordered x = (da_0, db_0, da_1, db_1, ..., theta_0, ..., theta_{n-1}) and
    the loads come back in the same order (force a, b per joint, then the moments).
    Planar vectors are complex numbers a + i b (a axial, b lateral), so turning by theta is
    a product with e^(i theta).
    """

    def __init__(self, g: JointGeometry, n: int) -> None:
        self.geometry = g
        self.n = n
        m = 2 * n
        self.m = m
        e = g.axis[:, 0] + 1j * g.axis[:, 1]
        w = np.conj(e) / g.length                    # world vector -> (dx + i dy) per length
        att = g.attach[:, 0] + 1j * g.attach[:, 1]   # A_k0 - C0
        off = (g.c0[0] - g.base[:, 0]) + 1j * (g.c0[1] - g.base[:, 1])
        sf = g.bending_stiffness / g.length ** 2
        sm = g.bending_stiffness / g.length
        fd = sf * e                                  # (p + i f) -> link force [N]
        tile = np.tile
        self.joint_of_beam = np.repeat(np.arange(n), 2)
        self.attach = tile(att, n)
        self.to_beam = tile(w, n)
        self.offset = tile(off - 1.0 / w, n)         # (rho + shift + offset) w = dx + i dy
        self.force_dir = tile(fd, n)
        self.sm = tile(sm, n)
        # BCM (Eqs. 1, 2, 4): (q^T U q / 2, q^T V q) from (dy^2, dy a, a^2) and (f, m) from
        # (dy, a, p dy, p a, p^2 dy, p^2 a)
        self.quadratic = np.array([[UC[0, 0] / 2, UC[0, 1], UC[1, 1] / 2],
                                   [VC[0, 0], 2 * VC[0, 1], VC[1, 1]]])
        self.moments = np.array([[G[0, 0], G[0, 1], PC[0, 0], PC[0, 1], QC[0, 0], QC[0, 1]],
                                 [G[0, 1], G[1, 1], PC[0, 1], PC[1, 1], QC[0, 1], QC[1, 1]]])
        self.inv_d = tile(g.inv_d, n)
        self.axial = tile(sf / g.axial_stiffness, n)   # p -> P / (E A)
        self.half_t_over_l = tile(0.5 * g.t_over_l, n)
        # Jacobian constants: (U q, V q) from (dy, a); k00, k01, k11 and dK/dp from (1, p, p^2)
        self.uv = np.array([[UC[0, 0], UC[0, 1]], [UC[0, 1], UC[1, 1]],
                            [VC[0, 0], VC[0, 1]], [VC[0, 1], VC[1, 1]]])
        self.stiffness = np.array([[G[0, 0], PC[0, 0], QC[0, 0]], [G[0, 1], PC[0, 1], QC[0, 1]],
                                   [G[1, 1], PC[1, 1], QC[1, 1]],
                                   [PC[0, 0], 2 * QC[0, 0], 0.0], [PC[0, 1], 2 * QC[0, 1], 0.0],
                                   [PC[1, 1], 2 * QC[1, 1], 0.0]])
        # per-beam d(dx, dy, a)/d(da, db, theta) (column theta varies with the turn) and
        # d(Fa, Fb, M)/d(p, f, m) (row M's first two columns vary with the arm)
        wt, fdt, smt = self.to_beam, self.force_dir, self.sm
        d_kin = np.zeros((m, 3, 3))
        d_kin[:, 0, 0], d_kin[:, 0, 1] = wt.real, -wt.imag
        d_kin[:, 1, 0], d_kin[:, 1, 1] = wt.imag, wt.real
        d_kin[:, 2, 2] = 1.0
        self._d_kin = d_kin
        d_out = np.zeros((m, 3, 3))
        d_out[:, 0, 0], d_out[:, 0, 1] = fdt.real, -fdt.imag
        d_out[:, 1, 0], d_out[:, 1, 1] = fdt.imag, fdt.real
        d_out[:, 2, 2] = smt
        self._d_out = d_out
        self._iw = 1j * wt
        self._fd = fdt
        self._k_rows = np.array([[0, 1], [1, 2]])     # K = [[k00, k01], [k01, k11]]

    def evaluate(self, shift: np.ndarray, turn: np.ndarray, theta: np.ndarray,
                 out: np.ndarray):
        """Link loads of the beams for link shifts ``shift`` = da + i db, ``turn`` = e^(i theta)
        and angles ``theta`` (each (n,)), written to ``out`` (3n,) in the solver's order.

        Returns ``work``, what :meth:`jacobian` and :meth:`strain` need.
        """
        n, m = self.n, self.m
        jb = self.joint_of_beam
        rho = turn[jb] * self.attach                  # attachment turned with the link
        q = (rho + (shift[jb] + self.offset)) * self.to_beam   # dx + i dy
        da = np.empty((2, m))                         # (dy, a) of every beam
        da[0] = q.imag
        da[1] = theta[jb]
        dy, a = da
        sq = np.empty((3, m))
        np.multiply(dy, dy, out=sq[0])
        np.multiply(dy, a, out=sq[1])
        np.multiply(a, a, out=sq[2])
        quad = self.quadratic @ sq                    # (q^T U q / 2, q^T V q)
        den = self.inv_d - quad[1]
        pf = np.empty(m, dtype=complex)               # p + i f
        p = pf.real
        np.divide(q.real + quad[0], den, out=p)
        pp = p * p
        poly = np.empty((6, m))
        poly[:2] = da
        np.multiply(p, dy, out=poly[2])
        np.multiply(p, a, out=poly[3])
        np.multiply(pp, dy, out=poly[4])
        np.multiply(pp, a, out=poly[5])
        fm = self.moments @ poly                      # f, m
        pf.imag = fm[0]
        force = pf * self.force_dir
        moment = self.sm * fm[1] + (rho.conj() * force).imag
        force2 = force.reshape(n, 2)
        moment2 = moment.reshape(n, 2)
        np.add(force2[:, 0], force2[:, 1], out=out[:2 * n].view(complex))
        np.add(moment2[:, 0], moment2[:, 1], out=out[2 * n:])
        return rho, da, den, pf, pp, fm, force

    def jacobian(self, work) -> np.ndarray:
        """(n, 3, 3) d(link force a, b, moment)/d(da, db, theta) of every joint.

        Per beam the chain rule d(Fa, Fb, M)/d(p, f, m) . d(p, f, m)/d(dx, dy, a) .
        d(dx, dy, a)/d(da, db, theta) as two batched 3x3 products, plus the turn of the
        moment arm of the beam force.
        """
        rho, da, den, pf, pp, fm, force = work
        m = self.m
        p = pf.real
        p_x = 1.0 / den
        uv = self.uv @ da                             # U q, V q
        p2 = p + p
        powers = np.empty((3, m))
        powers[0] = 1.0
        powers[1] = p
        powers[2] = pp
        k = self.stiffness @ powers                   # k00, k01, k11, dk00/dp, dk01/dp, dk11/dp
        # rows of d(p, f, m)/d(dx, dy, a): dp/d(.) times (1, df/dp, dm/dp), plus K for f, m
        bcm = np.empty((3, 3, m))
        dp = bcm[0]
        dp[0] = p_x
        np.multiply(uv[:2] + p2 * uv[2:], p_x, out=dp[1:])
        np.multiply(k[3] * da[0] + k[4] * da[1], dp, out=bcm[1])
        np.multiply(k[4] * da[0] + k[5] * da[1], dp, out=bcm[2])
        bcm[1:, 1:] += k[self._k_rows]
        d_kin = self._d_kin.copy()
        turned = self._iw * rho                       # d(dx + i dy)/dtheta
        d_kin[:, 0, 2] = turned.real
        d_kin[:, 1, 2] = turned.imag
        d_out = self._d_out.copy()
        lever = rho.conj() * self._fd
        d_out[:, 2, 0] = lever.imag
        d_out[:, 2, 1] = lever.real
        jac = d_out @ (bcm.transpose(2, 0, 1) @ d_kin)
        jac[:, 2, 2] -= (rho.conj() * force).real
        jac = jac.reshape(self.n, 2, 3, 3)
        return jac[:, 0] + jac[:, 1]

    def strain(self, work) -> np.ndarray:
        """Peak strain per joint (n,), as :func:`joint_strain`."""
        da, p = work[1], work[3].real
        six_dy = 6.0 * da[0]
        bending = np.maximum(np.abs(six_dy - 2.0 * da[1]), np.abs(4.0 * da[1] - six_dy))
        total = (self.half_t_over_l * bending + np.abs(p) * self.axial).reshape(-1, 2)
        return np.maximum(total[:, 0], total[:, 1])
