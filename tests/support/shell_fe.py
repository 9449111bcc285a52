"""Independent finite-element reference for the dry free vibration of the conical shell.

Solves the dimensionless axisymmetric equations (paper eqs. 2.13-2.14, gamma = epsilon = 0)

    nabla^4 w + (delta / x^2) (w + nu x u_x + u) = mu w,
    u_xx + u_x / x - u / x^2 + (nu x w_x - w) / x^2 = 0,      0 < x < 1,
    w = w_x = u = 0 at x = 0 and x = 1,

as the generalised eigenproblem K c = mu M c.  Nothing here uses the plate modes psi_n
(no Bessel functions): both w and u are expanded in C1 cubic Hermite elements on a mesh
graded towards the apex, and the weak form comes straight from the energy

    U = int (nabla^2 w)^2 x dx + delta int [e1^2 + 2 nu e1 e2 + e2^2] x dx,
    e1 = u_x,   e2 = (u + w) / x,        T = int w^2 x dx.

Varying U in w and u reproduces both equations above term by term, so the discrete
operators are symmetric and the Rayleigh-Ritz eigenvalues converge from above.  The
in-plane field carries no inertia (gamma = 0), so u is removed exactly by static
condensation, K = K_ww - K_wu K_uu^-1 K_uw, leaving a problem in w only.

Near the apex w ~ x^2 log x; the mesh x_i = (i/N)^grading resolves that singular layer
so the eigenvalues keep the O(N^-4) rate of smooth solutions.  On the first element the
retained shape functions vanish like x^2 (w) or x (u), so every 1/x factor cancels and
Gauss quadrature is exact there; elsewhere 1/x is smooth and a 16-point rule is ample.
"""

import numpy as np
from scipy.linalg import cho_factor, cho_solve, eigh

_GAUSS_POINTS = 16


def _hermite(t, h):
    """Cubic Hermite shape functions (value, slope at each end) and their x-derivatives."""
    t, h = np.broadcast_arrays(t, h)
    t2, t3 = t * t, t * t * t
    n = np.stack([1 - 3 * t2 + 2 * t3, h * (t - 2 * t2 + t3),
                  3 * t2 - 2 * t3, h * (t3 - t2)], axis=-1)
    dn = np.stack([(-6 * t + 6 * t2) / h, 1 - 4 * t + 3 * t2,
                   (6 * t - 6 * t2) / h, 3 * t2 - 2 * t], axis=-1)
    d2n = np.stack([(-6 + 12 * t) / h**2, (-4 + 6 * t) / h,
                    (6 - 12 * t) / h**2, (6 * t - 2) / h], axis=-1)
    return n, dn, d2n


def _assemble(delta, nu, n_elements, grading):
    nodes = np.linspace(0.0, 1.0, n_elements + 1) ** grading
    h = np.diff(nodes)[:, None]                                   # (ne, 1)
    gt, gw = np.polynomial.legendre.leggauss(_GAUSS_POINTS)
    t = 0.5 * (gt + 1.0)[None, :]                                 # (1, ng)
    x = nodes[:-1, None] + h * t                                  # (ne, ng)
    wq = 0.5 * gw[None, :] * h * x                                # Gauss weight times the x of x dx
    n, dn, d2n = _hermite(t, h)                                   # (ne, ng, 4)

    lap = d2n + dn / x[..., None]                                 # nabla^2 of each shape function
    kb = np.einsum('eq,eqi,eqj->eij', wq, lap, lap)
    me = np.einsum('eq,eqi,eqj->eij', wq, n, n)
    # Membrane strains for element dofs ordered (w1..w4, u1..u4).
    zeros = np.zeros_like(n)
    e1 = np.concatenate([zeros, dn], axis=-1)
    e2 = np.concatenate([n, n], axis=-1) / x[..., None]
    def form(a, b):
        return np.einsum('eq,eqi,eqj->eij', wq, a, b)
    km = form(e1, e1) + form(e2, e2) + nu * (form(e1, e2) + form(e2, e1))

    nd = 2 * (n_elements + 1)                                     # dofs per field
    loc = 2 * np.arange(n_elements)[:, None] + np.arange(4)[None, :]
    full = np.concatenate([loc, loc + nd], axis=1)                # w dofs then u dofs
    K = np.zeros((2 * nd, 2 * nd))
    M = np.zeros((nd, nd))
    for e in range(n_elements):                                   # cheap next to the eigensolve
        K[np.ix_(loc[e], loc[e])] += kb[e]
        K[np.ix_(full[e], full[e])] += delta * km[e]
        M[np.ix_(loc[e], loc[e])] += me[e]

    # Clamp w, w_x at both ends; u vanishes there but its slope stays free.
    w_free = np.arange(2, nd - 2)
    u_free = nd + np.setdiff1d(np.arange(nd), [0, nd - 2])
    return K, M, w_free, u_free


def dry_eigenvalues(delta: float, nu: float, count: int = 4, n_elements: int = 64,
                    grading: float = 2.0) -> np.ndarray:
    """Lowest `count` eigenvalues mu_n = alpha Omega_n^2 of the dry cone, ascending."""
    K, M, w, u = _assemble(delta, nu, n_elements, grading)
    kww = K[np.ix_(w, w)]
    if delta != 0.0:
        kwu = K[np.ix_(w, u)]
        kww = kww - kwu @ cho_solve(cho_factor(K[np.ix_(u, u)]), kwu.T)
    mww = M[np.ix_(w, w)]
    # The graded mesh spreads the spectrum over ~1/h_min^4, so solving K c = mu M c directly
    # would lose the small eigenvalues to rounding.  Solve the inverted pencil M c = (1/mu) K c
    # instead, after a symmetric Jacobi scaling: the wanted 1/mu are then its largest
    # eigenvalues and are computed to full relative accuracy.
    s = 1.0 / np.sqrt(np.diag(kww))
    n = len(w)
    theta = eigh(mww * np.outer(s, s), kww * np.outer(s, s), eigvals_only=True,
                 subset_by_index=[n - count, n - 1])
    return np.sort(1.0 / theta)
