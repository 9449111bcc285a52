"""Hydrodynamic loads (§3.3) in the paper's scales, batched over time: the singular
coefficient B (3.40), the pressure by the improved series (3.41)-(3.42), the plain series
(3.33)-(3.34) and the rigid cone (3.43), the force exactly and by the series (3.44), and the
quasi-static response of the shell to the rigid cone's load.

The exact force F = 2 pi (a B + sum b''_n f_n(a)) (NOTES) is the pressure (3.39) integrated
over the wetted disc: the singular term gives 2 pi a B and, with psi_0 = -1 (3.11),
-int phi_n r dr = int phi_n psi_0 r dr = int phi_0 psi_n r dr = f_n (3.10a) by the symmetry
of the disc's Neumann-to-Dirichlet map (the symmetry that makes S symmetric). Its scale is
rho V^2 R^2 / sin(beta) (NOTES erratum 1).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

__all__ = ["singular_coefficient", "force", "added_mass", "rigid_wetted_radius", "RIGID_ADOT",
           "rigid_singular_coefficient", "quasi_static_b", "pressure_modes", "pressure",
           "psi_moments", "force_series", "momentum"]

RIGID_ADOT = 4.0 / math.pi          # da/dt of the rigid cone: a = 4 t / pi


def singular_coefficient(a, adot, num):
    """B = (2/pi) a a' (1 - Q . b') (3.40); num = 1 - Q . b' is the numerator of (3.37)."""
    return (2.0 / math.pi) * a * adot * num


def force(a, B, bddot, f, vdot=None, m_a=None):
    """F = 2 pi (a B + b'' . f(a)) (+ m_a(a) v' with motion, (M12)): a, B, v' (...), b'' and
    f (..., N); m_a, added_mass(a) if the caller has it."""
    F = 2.0 * math.pi * (a * B + np.add.reduce(bddot * f, axis=-1))   # .sum(-1), no wrapper
    return F if vdot is None else F + (added_mass(a) if m_a is None else m_a) * vdot


def added_mass(a):
    """m_a = 4 a^3 / 3, the added mass of the wetted disc of radius a in a half-space, in
    units of rho R^3 (M10)."""
    return (4.0 / 3.0) * np.asarray(a, dtype=float) ** 3


def momentum(a, v, bdot, f, P, gamma: float, m_a=None):
    """P_f + P_e = m_a(a) v + 2 pi f(a).b' - (2 pi / gamma) P.b' in units of rho R^3 V: the
    water's momentum (M19, F = dP_f/dt by (M12)) and the shell's elastic momentum relative to
    the frame (M18), downward positive; a, v (...), b', f (..., N), P (N,); m_a as in force.
    With the body's M V it makes the momentum that only gravity changes, (M34)."""
    return ((added_mass(a) if m_a is None else m_a) * v
            + 2.0 * math.pi * np.add.reduce(f * bdot, axis=-1)
            - (2.0 * math.pi / gamma) * (bdot @ P))


def rigid_wetted_radius(t):
    """a = 4 t / pi of the rigid cone, 1 once it is fully wetted (t >= pi/4)."""
    return np.minimum(RIGID_ADOT * np.asarray(t, dtype=float), 1.0)


def rigid_singular_coefficient(a):
    """B = 8 a / pi^2 of the rigid cone (3.43): p = B / sqrt(a^2 - r^2)."""
    return 8.0 * np.asarray(a, dtype=float) / math.pi**2


def quasi_static_b(tables, alpha: float, gamma: float, delta: float, a, B=None, vdot=None,
                   P=None, gs: float = 0.0) -> np.ndarray:
    """Static modal amplitudes under the rigid cone's pressure at wetted radius a:
    (D + delta T) b = alpha gamma p_n, p_n = int p^(R) psi_n r dr = (8 a^2 / pi^2) Q_n(a) at
    constant speed; with motion (B, v' and P = int psi r dr given) p_n = a B Q_n - v' f_n
    (the singular load and the added-mass pressure) plus the frame's inertia
    alpha (v' - gs) P, gs the frame's acceleration at contact (M5); shape (*a.shape, N)."""
    a = np.asarray(a, dtype=float)
    if B is None:
        p_n = (8.0 * a[..., None] ** 2 / math.pi**2) * tables.hydro.Q(a)
        load = alpha * gamma * p_n
    else:
        Q, _, _, f = tables.hydro.at(a)
        vdot = np.asarray(vdot, dtype=float)[..., None]
        load = alpha * gamma * ((a * np.asarray(B))[..., None] * Q - vdot * f) + \
            alpha * (vdot - gs) * P
    flat = load.reshape(-1, tables.n_modes)
    return np.linalg.solve(tables.K(delta), flat.T).T.reshape(load.shape)


def pressure_modes(bddot, K_alpha_b, gamma: float, frame=None):
    """p_n of (3.34): (b'' + K b / alpha) / gamma; with motion less the frame's d'Alembert
    load `frame` = (v' - gs) P (M7), which is not a pressure."""
    if frame is None:
        return (bddot + K_alpha_b) / gamma
    return (bddot + K_alpha_b - frame) / gamma


def pressure(r, a, B, p_n, Q, psi, impact, method: str = "improved"):
    """p(r, t) on the shell at radii r (X,) for times with wetted radius a (T,), B (T,),
    p_n (T, N), Q = Q(a) (T, N), psi = psi_n(r) (N, X) and impact (T,) True during the
    impact stage; shape (T, X). 'improved' (3.41)-(3.42), 'series' (3.33) over the whole
    cone (its values on the dry part are the truncation error of fig. 11), 'rigid' (3.43)."""
    inside = r[None, :] < a[:, None]
    gap = np.sqrt(np.where(inside, a[:, None] ** 2 - r[None, :] ** 2, 1.0))
    singular = np.where(inside & impact[:, None], 1.0 / gap, 0.0)
    if method == "rigid":
        return np.where(impact[:, None], rigid_singular_coefficient(a)[:, None] * singular,
                        0.0)
    if method == "series":
        return p_n @ psi
    p_tilde = p_n - (a * B)[:, None] * Q                                   # (3.42)
    p = B[:, None] * singular + p_tilde @ psi
    # (3.41) holds on the wetted disc; p = 0 on the dry part during the impact stage
    return np.where(impact[:, None] & ~inside, 0.0, p)


def psi_moments(modes, a) -> np.ndarray:
    """int_0^a psi_n(r) r dr, shape (len(a), N), from int z Z0(z) dz = z Z1(z) for the
    Bessel parts (Y0 and K0 with their limits at 0 subtracted)."""
    a = np.atleast_1d(a)
    lam = modes.lam[None, :]
    z = lam * a[:, None]
    zs = np.maximum(z, 1e-300)
    # C_n [a J1 - a I1] / lam, with I1 scaled against C_n ~ e^-lam
    ci = modes.C_scaled[None, :] * np.exp(zs - lam) * special.ive(1, zs)
    cj = modes.C[None, :] * special.j1(zs)
    bessel = a[:, None] * (cj - ci - special.y1(zs) + (2 / np.pi) * special.k1(zs)) / lam
    out = modes.A[None, :] * (bessel - 4.0 / (np.pi * lam**2))
    return np.where(z > 1e-8, out, 0.0)


def force_series(a, B, p_n, Q, moments):
    """The force by the series (3.44): 2 pi a B H(1 - a) + 2 pi sum p~_n int_0^a psi_n r dr;
    converges slowly near a = 1 (NOTES)."""
    p_tilde = p_n - (a * B)[:, None] * Q
    return 2 * np.pi * (a * B * (a < 1) + (p_tilde * moments).sum(axis=1))
