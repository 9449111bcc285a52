"""The penetration stage (§3.2): system (3.22) with a = 1, solved exactly in wet modes.

With K = D + delta T, M = I + gamma S(1) and K B = mu M B, B^T M B = I (NOTES erratum 2, in
place of the printed (3.25), (3.29)-(3.32)):
    b(t) = B C(t),  C'' + (mu / alpha) C = 0,
    C(t*) = B^T M b(t*),   C'(t*) = B^T g(t*+0) = B^T M b'(t*),
since M b' = q - gamma f(1) = g is continuous through t* (3.21). The energy
    E = (1/2) b'^T M b' + b^T K b / (2 alpha)
is conserved exactly by this solution.
"""

from __future__ import annotations

import numpy as np

from ..core.wetdry import modal_basis

__all__ = ["Penetration"]


class Penetration:
    def __init__(self, tables, alpha, gamma, delta, t_star, b_star, bdot_star):
        basis = modal_basis(tables, delta, gamma)
        self.B, self.M, self.K = basis.B, basis.M, basis.K
        self.Omega = np.sqrt(basis.mu / alpha)        # dimensionless angular frequencies
        self.alpha = alpha
        self.t_star = float(t_star)
        self.C0 = self.B.T @ (self.M @ b_star)
        self.Cdot0 = self.B.T @ (self.M @ bdot_star)

    def states(self, t):
        """b, b', b'' at the dimensionless times t >= t*, shape (K,) -> three (K, N)."""
        C, Cdot = self._modal((np.asarray(t, dtype=float).reshape(-1) - self.t_star)[:, None])

        # B @ c for each row c, one matrix-vector product per time: a time's values then do
        # not depend on the other times evaluated with it.
        def B_times(X):
            return np.matmul(self.B, X[..., None])[..., 0]
        return B_times(C), B_times(Cdot), -B_times(self.Omega**2 * C)

    def _modal(self, tau):
        """The wet-mode amplitudes C and C' a time tau after t* (a number, or (K, 1))."""
        c, s = np.cos(self.Omega * tau), np.sin(self.Omega * tau)
        return (self.C0 * c + self.Cdot0 / self.Omega * s,
                -self.C0 * self.Omega * s + self.Cdot0 * c)

    def energy(self, b, bdot) -> float:
        return 0.5 * bdot @ self.M @ bdot + b @ self.K @ b / (2 * self.alpha)
