"""Conical-shell terms: the membrane stiffness T (3.18), D = diag(lambda^4), the tangential
displacement u (2.17)-(2.18) and the strains (2.19)-(2.20).

With u eliminated through (2.17)-(2.18) the membrane term of (2.13) becomes
    w + nu x u_x + u = (1 - nu^2) [w + x I1/2 - I0/(2x)] + (1 + nu) C x,
    I0(x) = int_0^x w,  I1(x) = int_0^x w / s^2 ds,  C from (2.18),
whose projection on psi_m gives (3.18). The strain signs follow NOTES erratum 3: with w up
and u towards the tip, the membrane strains are -sqrt(delta/3) u_x and -sqrt(delta/3)(u+w)/x.
"""

from __future__ import annotations

import numpy as np

from .modes import PlateModes
from .quadrature import gauss_legendre

__all__ = ["stiffness_T", "ModeIntegrals"]


def _cumulative_matrix(order: int):
    """Gauss nodes s on [-1, 1] and the matrix giving int_{-1}^{s_i} p for the polynomial p
    interpolating values at the nodes (spectral integration)."""
    from numpy.polynomial import legendre as L
    s, w = gauss_legendre(order)
    vander = L.legvander(s, order - 1)
    coef_of_values = np.linalg.inv(vander)                   # values -> Legendre coefs
    integrals = np.empty((order, order))
    for k in range(order):
        c = np.zeros(order)
        c[k] = 1.0
        integrals[:, k] = L.legval(s, L.legint(c, lbnd=-1.0))
    return s, w, integrals @ coef_of_values


def stiffness_T(modes: PlateModes, nu: float, order: int = 20) -> np.ndarray:
    """The symmetric membrane matrix T(nu) of (3.18)."""
    from .quadrature import graded_breaks
    breaks = graded_breaks(min(0.1, 3.0 / modes.lam[-1]), levels=14)
    s, w, cum = _cumulative_matrix(order)
    half = 0.5 * np.diff(breaks)[:, None]
    r = breaks[:-1, None] + half * (s + 1.0)                 # (P, G)
    weights = half * w
    psi = modes.psi(r)                                       # (N, P, G)
    # Psi_n(r) = int_0^r psi_n: panel-local cumulative integrals plus the running total.
    local = np.einsum("ij,npj->npi", cum, psi) * half
    totals = np.einsum("npj,pj->np", psi, weights)
    offset = np.concatenate([np.zeros((modes.n_modes, 1)),
                             np.cumsum(totals, axis=1)[:, :-1]], axis=1)
    Psi = local + offset[..., None]
    P = totals.sum(axis=1)                                   # int_0^1 psi_n
    psi_f, Psi_f, r_f, w_f = psi.reshape(modes.n_modes, -1), Psi.reshape(modes.n_modes, -1), \
        r.ravel(), weights.ravel()
    A1 = (psi_f * (w_f / r_f)) @ psi_f.T                     # int psi_m psi_n / r
    A2 = (psi_f * (w_f / r_f**2)) @ Psi_f.T                  # int psi_m Psi_n / r^2
    T = 0.5 * (1 + nu) ** 2 * np.outer(P, P) + (1 - nu**2) * (A1 - 0.5 * A2 - 0.5 * A2.T)
    return 0.5 * (T + T.T)


class ModeIntegrals:
    """psi_n and the integrals of (2.17)-(2.18) at fixed points x in (0, 1]: what w, u, u_x
    and the strains need, evaluated once per set of points (gauges, plot grids)."""

    def __init__(self, modes: PlateModes, nu: float, x, order: int = 48):
        x = np.atleast_1d(np.asarray(x, dtype=float))
        if np.any(~np.isfinite(x)) or np.any(x <= 0) or np.any(x > 1):
            raise ValueError("positions must satisfy 0 < x/R <= 1")
        self.x = x
        self.nu = nu
        self.psi = modes.psi(x)                              # (N, X)
        self.dpsi = modes.psi(x, 1)
        self.d2psi = modes.psi(x, 2)
        # I0 = int_0^x psi, I1 = int_0^x psi / s^2 with s = x v^4: the substitution turns the
        # log singularity of psi / s^2 at 0 into v^3 log v, which Gauss integrates well.
        v, wv = gauss_legendre(order)
        v = 0.5 * (v + 1.0)
        wv = 0.5 * wv
        self.I0, self.I1 = self._integrals(modes, x, v, wv)
        i0_1, i1_1 = self._integrals(modes, np.array([1.0]), v, wv)
        # C of (2.18) per mode
        self.C = -(1 - nu) / 2 * i1_1[:, 0] + (1 + nu) / 2 * i0_1[:, 0]

    @staticmethod
    def _integrals(modes, x, v, wv, chunk_doubles: int = 2_000_000):
        # Panels in v keep the quadrature accurate for high modes (psi oscillates in s).
        n_pan = max(1, int(np.ceil(modes.lam[-1] / 8.0)))
        edges = np.linspace(0.0, 1.0, n_pan + 1)
        vv = (edges[:-1, None] + (edges[1:] - edges[:-1])[:, None] * v).ravel()
        ww = ((edges[1:] - edges[:-1])[:, None] * wv).ravel()
        I0 = np.empty((modes.n_modes, len(x)))
        I1 = np.empty_like(I0)
        # Points in chunks: psi at all nodes is N x X x G doubles, too much for fine grids.
        step = max(1, chunk_doubles // (modes.n_modes * len(vv)))
        for i in range(0, len(x), step):
            xs = x[i:i + step]
            s = xs[:, None] * vv**4                          # (X, G)
            jac = 4.0 * xs[:, None] * vv**3 * ww
            psi = modes.psi(s)                               # (N, X, G)
            I0[:, i:i + step] = np.einsum("nxg,xg->nx", psi, jac)
            I1[:, i:i + step] = np.einsum("nxg,xg->nx", psi, jac / np.maximum(s, 1e-300) ** 2)
        return I0, I1

    def u(self):
        """U_n(x): u = sum b_n U_n (2.17), shape (N, X)."""
        x, nu = self.x, self.nu
        return self.C[:, None] * x + (1 - nu) / 2 * x * self.I1 - (1 + nu) / (2 * x) * self.I0

    def du(self):
        """U_n'(x) = C + (1-nu)/2 I1 - nu psi/x + (1+nu)/2 I0/x^2."""
        x, nu = self.x, self.nu
        return self.C[:, None] + (1 - nu) / 2 * self.I1 - nu * self.psi / x \
            + (1 + nu) / 2 * self.I0 / x**2

    def strain_operators(self, delta: float):
        """Linear maps from b (dimensionless) to the strains in units of eps_sc, (2.19)-(2.20).

        Returns a dict of (N, X) arrays O with strain = b @ O * eps_sc: membrane parts are
        tension-positive (erratum 3); inner = membrane - bending, outer = membrane + bending,
        bending_xx = w_xx and bending_tt = w_x / x (the upper, dry surface is 'inner')."""
        k = np.sqrt(delta / 3.0)
        x = self.x
        xx_m = -k * self.du()
        tt_m = -k * (self.u() + self.psi) / x
        xx_b = self.d2psi
        tt_b = self.dpsi / x
        return {
            "xx_inner": xx_m - xx_b, "xx_outer": xx_m + xx_b,
            "tt_inner": tt_m - tt_b, "tt_outer": tt_m + tt_b,
            "xx_membrane": xx_m, "xx_bending": xx_b,
            "tt_membrane": tt_m, "tt_bending": tt_b,
        }
