"""Scolan's modes: the circular plate clamped at its centre and its edge, (3.1)-(3.4).

    psi_n(r) = A_n { C_n [J0(l r) - I0(l r)] - Y0(l r) - (2/pi) K0(l r) },   l = lambda_n,

normalised by (3.2). Two numerical traps are handled here (NOTES, "Numerical facts"):

* I0 grows like e^l and C_n ~ e^-l, so C_n I0(l r) is formed from the exponentially scaled
  ive(0, l r) and the scaled coefficient Ct_n = C_n e^l: no overflow for any N.
* Near r = 0, Y0 + (2/pi) K0 cancels to O(r^2 log r); for l r < SERIES_Z the mode and its
  derivatives come from the exact ascending series
      psi/A = -2 sum_{k odd} (z/2)^{2k} / (k!)^2 [C - (2/pi)(ln(z/2) + gamma_E - H_k)],
  where H_k is the k-th harmonic number (from the ascending series of J0, I0, Y0, K0).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from .quadrature import gauss_panels, graded_breaks

__all__ = ["PlateModes", "plate_eigenvalues", "singular_part"]

SERIES_Z = 2.0
_EULER = np.euler_gamma
_K_ODD = np.arange(1, 42, 2)                    # odd k of the series; 1/(41!)^2 is negligible
_H = np.array([np.sum(1.0 / np.arange(1, k + 1)) for k in _K_ODD])
_A_K = np.exp(-_K_ODD * np.log(4.0) - 2.0 * special.gammaln(_K_ODD + 1.0))


def singular_part(x, deriv: int = 0) -> np.ndarray:
    """g(x) = Y0(x) + (2/pi) K0(x) (deriv 0) or g1(x) = Y1(x) + (2/pi) K1(x) = -g'(x) (deriv 1),
    the part of psi_n that needs quadrature in Q_n; series below SERIES_Z (cancellation)."""
    x = np.asarray(x, dtype=float)
    out = np.empty(x.shape)
    small = x < SERIES_Z
    xs = np.maximum(x[small], 1e-300)[..., None]
    log_term = np.log(xs / 2) + _EULER - _H
    if deriv == 0:
        out[small] = -(4 / np.pi) * (_A_K * xs ** (2 * _K_ODD) * log_term).sum(-1)
        xb = x[~small]
        out[~small] = special.y0(xb) + (2 / np.pi) * special.k0(xb)
    elif deriv == 1:
        out[small] = (4 / np.pi) * (_A_K * xs ** (2 * _K_ODD - 1)
                                    * (2 * _K_ODD * log_term + 1.0)).sum(-1)
        xb = x[~small]
        out[~small] = special.y1(xb) + (2 / np.pi) * special.k1(xb)
    else:
        raise ValueError(f"deriv must be 0 or 1, got {deriv}")
    return out


def _dispersion(lam):
    """psi'(1) = 0 with C_n from psi(1) = 0, multiplied by -e^-lam to stay finite."""
    g0 = special.y0(lam) + (2 / np.pi) * special.k0(lam)
    g1 = special.y1(lam) + (2 / np.pi) * special.k1(lam)
    e = np.exp(-lam)
    return g0 * (special.j1(lam) * e + special.ive(1, lam)) - \
        (special.j0(lam) * e - special.ive(0, lam)) * g1


def plate_eigenvalues(n_modes: int) -> np.ndarray:
    """lambda_1..lambda_N of (3.1); lambda_n -> (n + 1/2) pi for large n."""
    from scipy import optimize      # lazy: scipy.optimize costs ~0.3 s to import
    lam = []
    # Roots are about pi apart and close to (n + 1/2) pi: bracket each one on a fine scan.
    grid = np.arange(1.0, (n_modes + 2) * np.pi, 0.05)
    values = _dispersion(grid)
    for i in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]:
        lam.append(optimize.brentq(_dispersion, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-15))
        if len(lam) == n_modes:
            break
    if len(lam) < n_modes:
        raise RuntimeError(f"found only {len(lam)} of {n_modes} plate eigenvalues")
    return np.array(lam)


class PlateModes:
    """The first N orthonormal plate modes psi_n and their r-derivatives, on 0 <= r <= 1."""

    def __init__(self, n_modes: int, lam=None, amplitude=None):
        self.n_modes = int(n_modes)
        self.lam = plate_eigenvalues(self.n_modes) if lam is None else np.asarray(lam, float)
        lam = self.lam
        g0 = special.y0(lam) + (2 / np.pi) * special.k0(lam)
        # (3.4), scaled: Ct = C e^lam
        self.C_scaled = g0 / (special.j0(lam) * np.exp(-lam) - special.ive(0, lam))
        # C itself only enters the series at small l r, where C e^-l underflowing to 0 is right.
        self.C = self.C_scaled * np.exp(-lam)
        self.A = np.ones(self.n_modes) if amplitude is None else np.asarray(amplitude, float)
        if amplitude is None:
            r, w = self.radial_rule()
            self.A = 1.0 / np.sqrt(np.einsum("nr,r->n", self.psi(r) ** 2, r * w))

    # ----------------------------------------------------------------- rules
    def radial_rule(self, order: int = 20):
        """Composite Gauss rule on [0, 1] resolving the N-th mode and r^2 log r at 0."""
        width = min(0.1, 3.0 / self.lam[-1])
        return gauss_panels(graded_breaks(width, levels=12), order)

    # ------------------------------------------------------------ evaluation
    def psi(self, r, deriv: int = 0) -> np.ndarray:
        """d^deriv psi_n / dr^deriv at r, shape (N, *r.shape); deriv in 0, 1, 2."""
        r = np.asarray(r, dtype=float)
        lam = self.lam.reshape((-1,) + (1,) * r.ndim)
        z = lam * r
        out = np.empty(z.shape)
        small = z < SERIES_Z
        if np.any(small):
            idx = np.nonzero(small)
            out[idx] = self._series(z[idx], np.broadcast_to(self.C.reshape(lam.shape),
                                                             z.shape)[idx], deriv)
        if not np.all(small):
            idx = np.nonzero(~small)
            lam_b = np.broadcast_to(lam, z.shape)[idx]
            ct = np.broadcast_to(self.C_scaled.reshape(lam.shape), z.shape)[idx]
            out[idx] = self._bessel(z[idx], lam_b, ct, deriv)
        return out * (self.A.reshape(lam.shape) * lam ** deriv)

    @staticmethod
    def _bessel(z, lam, ct, deriv):
        """psi/A (or its z-derivatives) from Bessel functions; needs z >= SERIES_Z."""
        e_minus = np.exp(-lam)
        e_shift = np.exp(z - lam)                  # e^{l (r - 1)}: scales I0, I1 back
        if deriv == 0:
            return ct * (e_minus * special.j0(z) - e_shift * special.ive(0, z)) \
                - special.y0(z) - (2 / np.pi) * special.k0(z)
        if deriv == 1:
            return ct * (-e_minus * special.j1(z) - e_shift * special.ive(1, z)) \
                + special.y1(z) + (2 / np.pi) * special.k1(z)
        if deriv == 2:
            j1, y1, k1 = special.j1(z), special.y1(z), special.k1(z)
            i1 = special.ive(1, z)
            return ct * (e_minus * (-special.j0(z) + j1 / z)
                         - e_shift * (special.ive(0, z) - i1 / z)) \
                + special.y0(z) - y1 / z - (2 / np.pi) * (special.k0(z) + k1 / z)
        raise ValueError(f"deriv must be 0, 1 or 2, got {deriv}")

    @staticmethod
    def _series(z, c, deriv):
        """psi/A (or z-derivatives) from the ascending series; accurate for z < SERIES_Z."""
        z = z[..., None]
        if deriv < 2:
            z = np.maximum(z, 1e-300)             # psi(0) = psi'(0) = 0, not 0 * log 0
        m = 2.0 * _K_ODD
        ck = c[..., None] - (2 / np.pi) * (_EULER - math.log(2.0) - _H)
        log_z = np.log(z)
        core = ck - (2 / np.pi) * log_z           # c_k - (2/pi) ln z
        if deriv == 0:
            terms = z ** m * core
        elif deriv == 1:
            terms = z ** (m - 1) * (m * core - 2 / np.pi)
        elif deriv == 2:
            terms = z ** (m - 2) * (m * (m - 1) * core - (2 / np.pi) * (2 * m - 1))
        else:
            raise ValueError(f"deriv must be 0, 1 or 2, got {deriv}")
        return -2.0 * (terms * _A_K).sum(axis=-1)
