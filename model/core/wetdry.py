"""Dry and wet modes of the conical shell (§3.2, §4.1) and the regime of the impact (3.26).

The eigenproblem (3.23) is solved as the generalized symmetric problem
    (D + delta T) B = mu (I + gamma S(1)) B,     B^T (I + gamma S(1)) B = I,
(gamma = 0 for dry modes): the printed (I + gamma S)^-1 (D + delta T) is not symmetric and the
wet modes are orthogonal with weight M, not with weight r (NOTES erratum 2). The frequencies
are omega_n = sqrt(mu_n) sqrt(D / (rho_s h R^4)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .cone import Cone
from .tables import Tables, get_tables

__all__ = ["ModalBasis", "modal_basis", "frequencies", "time_ratio", "regime",
           "REGIME_THRESHOLDS"]

# T_im / T_1^(w) below 1: the impact is over before the first wet mode completes a period and
# the largest response comes later, in free vibration (impulsive); above 2: the load rises over
# more than two periods and the shell follows it almost statically (quasi-static); between:
# dynamic. These bounds reproduce the paper's labels of its three cases (0.558 impulsive, 1.13
# dynamic, 2.26 quasi-static, §4) and sit where the dynamic amplification of a single-degree
# oscillator under a load ramp, 1 + |sin(pi r)| / (pi r), first falls below 1.16 (r = 2).
REGIME_THRESHOLDS = (1.0, 2.0)


@dataclass(frozen=True, eq=False)
class ModalBasis:
    """Eigenpairs of K B = mu M B: mu ascending, columns of B are the modes in the psi basis."""
    mu: np.ndarray
    B: np.ndarray
    K: np.ndarray
    M: np.ndarray

    def shapes(self, tables: Tables, r) -> np.ndarray:
        """W_n(r) = sum_j B_jn psi_j(r), normalised to max |W_n| = 1 with W_n's largest
        excursion positive (the paper's fig. 5 convention), shape (N, *r.shape)."""
        W = np.einsum("jn,j...->n...", self.B, tables.modes.psi(r))
        flat = W.reshape(W.shape[0], -1)
        peak = flat[np.arange(flat.shape[0]), np.abs(flat).argmax(axis=1)]
        return W / peak.reshape((-1,) + (1,) * (W.ndim - 1))


def modal_basis(tables: Tables, delta: float, gamma: float = 0.0) -> ModalBasis:
    K = tables.K(delta)
    M = tables.M(gamma) if gamma else np.eye(tables.n_modes)
    mu, B = linalg.eigh(K, M)
    return ModalBasis(mu, B, K, M)


def _cone_basis(cone: Cone, n_modes: int, wet: bool) -> ModalBasis:
    tables = get_tables(n_modes, cone.nu)
    return modal_basis(tables, cone.delta, cone.gamma if wet else 0.0)


def frequencies(cone: Cone, n_modes: int = 20, wet: bool = True, count: int = 4) -> np.ndarray:
    """The `count` lowest natural frequencies [Hz] of the dry or fully wetted cone."""
    mu = _cone_basis(cone, n_modes, wet).mu[:count]
    return np.sqrt(mu) * cone.omega_scale / (2 * math.pi)


def time_ratio(cone: Cone, n_modes: int = 20) -> float:
    """T_im / T_1^(w) = Omega_1^(w) / 8 = sqrt(mu_1^(w) / alpha) / 8 (3.26)."""
    mu1 = _cone_basis(cone, n_modes, True).mu[0]
    return math.sqrt(mu1 / cone.alpha) / 8.0


def regime(ratio: float) -> str:
    """'impulsive', 'dynamic' or 'quasi-static' from T_im / T_1^(w) (REGIME_THRESHOLDS)."""
    low, high = REGIME_THRESHOLDS
    return "impulsive" if ratio < low else ("quasi-static" if ratio > high else "dynamic")
