"""Added-mass tables of the plate wetted over r < a: Q_n (3.13), Q'_n (3.38a), S(a) (3.15),
S'(a) (3.38b), f(a) (3.10a, 3.36), and the potentials phi_0, phi_n on the disc (3.12)-(3.14).

Q_n splits into a part with a closed form and a universal part:
    Q_n(xi) = A_n { C_n [j0(z) - i0(z)] - G0(z) },  z = lambda_n xi,
    Q'_n(xi) = A_n lambda_n { -C_n [j1(z) + i1(z)] + G1(z) },
with the spherical Bessel functions j0 = sin z / z, i0 = sinh z / z, j1, i1 (Sonine's integral
of J0, I0 over the quarter circle) and
    G0(z) = int_0^{pi/2} g(z sin t) sin t dt,   G1(z) = int_0^{pi/2} g1(z sin t) sin^2 t dt,
g = Y0 + (2/pi) K0, g1 = Y1 + (2/pi) K1. G0, G1 do not depend on n: they are tabulated once
on [0, lambda_N] and every Q_n is read off them.

Q_n and Q'_n are then stored as piecewise Chebyshev interpolants in a; S and f are their
exact integrals, S' = (2/pi) a^2 Q Q^T and f' = -(2/pi) a^2 Q: S(a) = S(a_j) + the Gauss
integral of the interpolant over [a_j, a], exact for the polynomial, so S and f are
available at any a in [0, 1], not only on grid nodes (the paper used linear interpolation
on a grid of step 0.002).
"""

from __future__ import annotations

import numpy as np
from scipy import special

from .modes import PlateModes, singular_part
from .quadrature import ChebyshevPanels, gauss_legendre, graded_breaks

__all__ = ["HydroTables"]

ORDER = 20            # Chebyshev degree per panel
PANEL_PHASE = 3.0     # lambda_N * panel width: about half a wavelength of the N-th mode


def _theta_rule(z_max: float):
    """Gauss rule on [0, pi/2] for integrands oscillating with phase up to z_max."""
    s, w = gauss_legendre(int(40 + np.ceil(z_max)))
    return 0.25 * np.pi * (s + 1.0), 0.25 * np.pi * w


def _universal_tables(z_max: float):
    """Chebyshev interpolants of G0(z), G1(z) on [0, z_max]."""
    breaks = graded_breaks(2.0 / z_max, levels=12, end=1.0) * z_max
    z = ChebyshevPanels.panel_nodes(breaks, ORDER)
    theta, w = _theta_rule(z_max)
    sin_t = np.sin(theta)
    arg = z[..., None] * sin_t
    g0 = (singular_part(arg, 0) * (w * sin_t)).sum(-1)
    g1 = (singular_part(arg, 1) * (w * sin_t**2)).sum(-1)
    return ChebyshevPanels.from_values(breaks, np.stack([g0, g1], axis=-1))


def _spherical_parts(modes: PlateModes, xi: np.ndarray):
    """C_n [j0 - i0](z) and C_n [j1 + i1](z) at z = lambda_n xi, shape (N, *xi.shape).

    i0, i1 grow like e^z and C_n decays like e^-lambda: for z >= 1 they are combined in the
    scaled form e^{z - lambda}; below, scipy's spherical functions are accurate as they are."""
    lam = modes.lam.reshape((-1,) + (1,) * xi.ndim)
    z = lam * xi
    C = modes.C.reshape(lam.shape)
    Ct = modes.C_scaled.reshape(lam.shape)
    zs = np.maximum(z, 1.0)
    ep, em = np.exp(zs - lam), np.exp(-zs - lam)
    i0_scaled = (ep - em) / (2 * zs)                          # e^-lambda i0(z)
    i1_scaled = (ep + em) / (2 * zs) - (ep - em) / (2 * zs**2)
    big = z >= 1.0
    p0 = np.where(big, Ct * (np.exp(-lam) * special.spherical_jn(0, z) - i0_scaled),
                  C * (special.spherical_jn(0, z) - special.spherical_in(0, np.minimum(z, 1.0))))
    p1 = np.where(big, Ct * (np.exp(-lam) * special.spherical_jn(1, z) + i1_scaled),
                  C * (special.spherical_jn(1, z) + special.spherical_in(1, np.minimum(z, 1.0))))
    return p0, p1


class HydroTables:
    """Q, Q', S, S', f of N plate modes as functions of the wetted radius a in [0, 1]."""

    def __init__(self, modes: PlateModes, breaks=None, coef=None, S_breaks=None,
                 f_breaks=None):
        self.modes = modes
        self.n_modes = modes.n_modes
        if coef is None:
            breaks, coef, S_breaks, f_breaks = self._build(modes)
        self.interp = ChebyshevPanels(breaks, coef)     # values (..., N, 2): Q and Q'
        self.S_breaks = np.asarray(S_breaks)            # S(a_j) at the panel breaks
        self.f_breaks = np.asarray(f_breaks)
        self.gauss = gauss_legendre(ORDER + 3)         # exact for a^2 Q_n Q_m per panel
        # Hot-path copies: coefficients of Q and of (Q, Q') as contiguous 2-D blocks per panel.
        self.coef_Q = np.ascontiguousarray(self.interp.coef[..., 0])
        self.coef_QdQ = np.ascontiguousarray(
            self.interp.coef.reshape(self.interp.coef.shape[0], self.interp.order + 1, -1))
        self.S1 = self.S(1.0)
        self.f1 = self.f(1.0)

    # ---------------------------------------------------------------- build
    @staticmethod
    def direct(modes: PlateModes, xi, universal=None):
        """Q_n(xi), Q'_n(xi) evaluated from their definitions, shape (N, *xi.shape) each."""
        xi = np.asarray(xi, dtype=float)
        universal = universal or _universal_tables(modes.lam[-1])
        lam = modes.lam.reshape((-1,) + (1,) * xi.ndim)
        A = modes.A.reshape(lam.shape)
        G = universal(lam * xi)
        p0, p1 = _spherical_parts(modes, xi)
        return A * (p0 - G[..., 0]), A * lam * (-p1 + G[..., 1])

    @classmethod
    def _build(cls, modes: PlateModes):
        universal = _universal_tables(modes.lam[-1])
        breaks = graded_breaks(min(0.1, PANEL_PHASE / modes.lam[-1]), levels=12)
        a = ChebyshevPanels.panel_nodes(breaks, ORDER)          # (P, ORDER+1)
        Q, dQ = cls.direct(modes, a, universal)                 # (N, P, ORDER+1)
        values = np.stack([Q, dQ], axis=-1).transpose(1, 2, 0, 3)   # (P, ORDER+1, N, 2)
        interp = ChebyshevPanels.from_values(breaks, values)
        s, w = gauss_legendre(ORDER + 3)
        n_panels = len(breaks) - 1
        S_breaks = np.zeros((n_panels + 1, modes.n_modes, modes.n_modes))
        f_breaks = np.zeros((n_panels + 1, modes.n_modes))
        for j in range(n_panels):
            dS, df = cls._panel_integrals(interp, j, breaks[j + 1], s, w)
            S_breaks[j + 1] = S_breaks[j] + dS
            f_breaks[j + 1] = f_breaks[j] + df
        return breaks, interp.coef, S_breaks, f_breaks

    @staticmethod
    def _panel_integrals(interp, j, a, s, w):
        """(2/pi) int x^2 Q Q^T dx and -(2/pi) int x^2 Q dx over [breaks[j], a]."""
        lo = interp.breaks[j]
        half = 0.5 * (a - lo)
        x = lo + half * (s + 1.0)
        hi = interp.breaks[j + 1]
        t = (2.0 * x - lo - hi) / (hi - lo)
        Q = interp.basis(t) @ interp.coef[j][..., 0]            # (G, N)
        weight = (2.0 / np.pi) * half * w * x**2
        return (Q.T * weight) @ Q, -(weight @ Q)

    # ------------------------------------------------------------- evaluate
    def _panels(self, a):
        """Panel index, its ends and the Chebyshev basis at the points a (flattened): the one
        look-up behind every evaluation below (ChebyshevPanels.locate)."""
        j, t = self.interp.locate(a)
        breaks = self.interp.breaks
        return j, breaks[j], breaks[j + 1], self.interp.basis(t)

    def Q(self, a) -> np.ndarray:
        """Q_n(a), shape (*a.shape, N). The root-finding of the output times evaluates
        t(a) = pi a / 4 + b.Q(a) (3.20) at every iterate and needs Q only, a small fraction
        of the cost of `at`."""
        a = np.asarray(a, dtype=float)
        j, _, _, basis = self._panels(a.reshape(-1))
        Q = np.matmul(basis[:, None, :], self.coef_Q[j])[:, 0]
        return Q.reshape(a.shape + (self.n_modes,))

    def dQ(self, a) -> np.ndarray:
        """Q'_n(a), shape (*a.shape, N)."""
        return self.at(a)[1]

    def S(self, a) -> np.ndarray:
        """Added-mass matrix S(a), shape (*a.shape, N, N)."""
        return self.at(a)[2]

    def f(self, a) -> np.ndarray:
        """f(a) = int_0^a phi_0 psi r dr, shape (*a.shape, N)."""
        return self.at(a)[3]

    def dS(self, a: float) -> np.ndarray:
        """S'(a) = (2/pi) a^2 Q Q^T (3.38b)."""
        Q = self.Q(a)
        return (2.0 / np.pi) * a * a * np.outer(Q, Q)

    def at(self, a):
        """(Q, Q', S, f) at the wetted radii a in [0, 1] (a number or an array): shapes
        (*a.shape, N), (*a.shape, N), (*a.shape, N, N) and (*a.shape, N). S and f are their
        values at the panel's lower break plus the Gauss integral of the interpolant of
        (2/pi) x^2 Q Q^T and -(2/pi) x^2 Q from there to a."""
        a = np.asarray(a, dtype=float)
        shape, N = a.shape, self.n_modes
        flat = a.reshape(-1)
        j, lo, hi, basis = self._panels(flat)
        QdQ = np.matmul(basis[:, None, :], self.coef_QdQ[j])[:, 0].reshape(len(flat), N, 2)
        s, w = self.gauss
        half = 0.5 * (flat - lo)
        x = lo[:, None] + half[:, None] * (s + 1.0)                         # (K, G)
        Bg = self.interp.basis((2.0 * x - (lo + hi)[:, None]) / (hi - lo)[:, None])
        Qg = np.matmul(Bg, self.coef_Q[j])                                 # (K, G, N)
        Qw = Qg * ((2.0 / np.pi) * half[:, None] * w * x * x)[..., None]
        S = self.S_breaks[j] + np.matmul(Qg.transpose(0, 2, 1), Qw)
        f = self.f_breaks[j] - Qw.sum(axis=1)
        return (QdQ[..., 0].reshape(shape + (N,)), QdQ[..., 1].reshape(shape + (N,)),
                S.reshape(shape + (N, N)), f.reshape(shape + (N,)))

    # ---------------------------------------------------------- potentials
    def phi(self, r, a: float, n_quad: int = 64) -> np.ndarray:
        """phi_n(r, 0, a) of (3.13) for n = 0..N (row 0 is the rigid-cone phi_0), r < a.

        phi_n = (2/pi) int_r^a xi Q_n(xi) / sqrt(xi^2 - r^2) dxi; with xi = sqrt(r^2 + s^2)
        the square-root singularity disappears: phi_n = (2/pi) int_0^sqrt(a^2-r^2) Q_n ds."""
        r = np.atleast_1d(np.asarray(r, dtype=float))
        smax = np.sqrt(np.clip(a * a - r * r, 0.0, None))
        s, w = gauss_legendre(n_quad)
        nodes = 0.5 * smax[:, None] * (s + 1.0)
        xi = np.sqrt(r[:, None] ** 2 + nodes**2)
        Q = self.Q(np.minimum(xi, 1.0))                         # (R, G, N)
        phi_n = (2 / np.pi) * 0.5 * smax[:, None] * np.einsum("g,rgn->rn", w, Q)
        phi_0 = -(2 / np.pi) * smax
        return np.concatenate([phi_0[:, None], phi_n], axis=1).T
