"""One flexural beam: the Beam-Constraint Model (paper Eqs. 1-4) and its section (Eq. 11).

BCM (Awtar et al.): a beam of length L, bending stiffness EI and in-plane thickness t,
clamped at its base, with tip loads P (axial), F (transverse), M. Normalised
(Eq. 3): p = PL^2/EI, f = FL^2/EI, m = ML/EI, dx = DX/L, dy = DY/L, a = tip slope.

    [f, m]^T = (G + p Pc + p^2 Qc) [dy, a]^T                                  (Eq. 1)
    dx = p / d - 1/2 q^T U q - p q^T V q,   d = 12 L^2 / t^2                    (Eq. 2)

Eq. 2 is printed with ``p_1`` in its last term; it is ``p_i`` (each beam's own load).
Given the tip's pose (dx, dy, a) the axial load follows in closed form,
p = (dx + q^T U q / 2) / (1/d - q^T V q); V is negative definite so the
denominator never vanishes. :func:`bcm_loads` returns the loads and their derivatives.
"""

from __future__ import annotations

import math

import numpy as np

# Eq. 4
G = np.array([[12.0, -6.0], [-6.0, 4.0]])
PC = np.array([[6.0 / 5.0, -1.0 / 10.0], [-1.0 / 10.0, 2.0 / 15.0]])
QC = np.array([[-1.0 / 700.0, 1.0 / 1400.0], [1.0 / 1400.0, -11.0 / 6300.0]])
UC = PC
VC = QC


def bcm_loads(dx: np.ndarray, dy: np.ndarray, a: np.ndarray, inv_d: np.ndarray,
              derivatives: bool = True):
    """Normalised loads (p, f, m) of beams whose tips sit at (dx, dy, a), Eqs. 1-2.

    All inputs broadcast; ``inv_d`` = t^2 / (12 L^2). With ``derivatives`` also returns
    the 3x3 matrix d(p, f, m)/d(dx, dy, a) as an array of shape (..., 3, 3).
    """
    quu = UC[0, 0] * dy * dy + 2 * UC[0, 1] * dy * a + UC[1, 1] * a * a
    qvv = VC[0, 0] * dy * dy + 2 * VC[0, 1] * dy * a + VC[1, 1] * a * a
    num = dx + 0.5 * quu
    den = inv_d - qvv
    p = num / den
    k00 = G[0, 0] + p * PC[0, 0] + p * p * QC[0, 0]
    k01 = G[0, 1] + p * PC[0, 1] + p * p * QC[0, 1]
    k11 = G[1, 1] + p * PC[1, 1] + p * p * QC[1, 1]
    f = k00 * dy + k01 * a
    m = k01 * dy + k11 * a
    if not derivatives:
        return p, f, m, None
    # dp/d(dx, dy, a)
    uq0 = UC[0, 0] * dy + UC[0, 1] * a
    uq1 = UC[0, 1] * dy + UC[1, 1] * a
    vq0 = VC[0, 0] * dy + VC[0, 1] * a
    vq1 = VC[0, 1] * dy + VC[1, 1] * a
    dp_dx = 1.0 / den
    dp_dy = (uq0 + 2 * p * vq0) * dp_dx
    dp_da = (uq1 + 2 * p * vq1) * dp_dx
    # dK/dp applied to q
    df_dp = (PC[0, 0] + 2 * p * QC[0, 0]) * dy + (PC[0, 1] + 2 * p * QC[0, 1]) * a
    dm_dp = (PC[0, 1] + 2 * p * QC[0, 1]) * dy + (PC[1, 1] + 2 * p * QC[1, 1]) * a
    jac = ((dp_dx, dp_dy, dp_da),
           (df_dp * dp_dx, k00 + df_dp * dp_dy, k01 + df_dp * dp_da),
           (dm_dp * dp_dx, k01 + dm_dp * dp_dy, k11 + dm_dp * dp_da))
    return p, f, m, jac


def peak_bending_strain(dy: np.ndarray, a: np.ndarray, thickness_over_length: np.ndarray
                        ) -> np.ndarray:
    """Peak surface bending strain of a beam with tip at (dy, a), from its cubic shape.

    The curvature of the BCM beam's cubic is (6 dy - 2 a)/L at the base and (4 a - 6 dy)/L at
    the tip; the surface strain is (t/2) times the curvature.
    """
    return 0.5 * thickness_over_length * np.maximum(np.abs(6 * dy - 2 * a), np.abs(4 * a - 6 * dy))


def rectangular_inertia(thickness_m: float, depth_m: float) -> float:
    """Second moment of area of a t x d rectangle about the axis across the bending plane."""
    return depth_m * thickness_m ** 3 / 12.0


def elliptical_inertia(outer_radius_m: float, inner_radius_m: float, thickness_m: float,
                       tilt_rad: float, height_m: float, samples: int = 81) -> float:
    """Mean second moment of area of a beam cut obliquely from a tube wall (paper Eq. 11).

    I(z_s) = integral over y' in (-t/2, t/2) of y'^2 [sqrt(ro^2 - X^2) - sqrt(ri^2 - X^2)] dy',
    X = y' cos(beta) - z_s tan(beta), averaged over z_s in (-h_b/2, h_b/2). The paper prints
    theta where the beam tilt beta belongs (theta is the joint angle, which cannot change a
    section). Evaluated with Gauss-Legendre quadrature in both variables.
    """
    nodes, weights = np.polynomial.legendre.leggauss(samples)
    y = 0.5 * thickness_m * nodes
    wy = 0.5 * thickness_m * weights
    z = 0.5 * height_m * nodes
    wz = 0.5 * weights  # mean over z: weights sum to 1
    x = y[None, :] * math.cos(tilt_rad) - z[:, None] * math.tan(tilt_rad)
    chord = (np.sqrt(np.clip(outer_radius_m ** 2 - x * x, 0.0, None))
             - np.sqrt(np.clip(inner_radius_m ** 2 - x * x, 0.0, None)))
    inertia_z = (chord * (y * y)[None, :] * wy[None, :]).sum(axis=1)
    return float((inertia_z * wz).sum())
