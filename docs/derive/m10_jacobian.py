"""The Jacobian (M23) of the momentum form in a, and the kernel's N x N elimination with it.

At a state taken from form A's solution (case 1, N = 8, a = 0.6), free drop (M = 5 kg,
g = 9.81) and prescribed v(t) = 1 - 0.25 sin 1.5t:
1. (M23) against central differences of dy/da = Phi/a' (common.FormA.rhs_a);
2. the elimination of the radau kernel with M replaced by G^-1 (M_free or M) and the t-row:
   (s I - L/a') x = r  solved directly and by
   x_t = r_t/s,  r~_b = r_b + w x_t/a',  (s^2 a'^2 G^-1 + K/alpha) x_b = a' r_p + s a'^2 G^-1 r~_b,
   x_p = a' G^-1 (s x_b - r~_b), for complex s.
"""

import math

import numpy as np

from common import Cone, FormA, Setup

PI = math.pi
cone = Cone.case1()
N = 8
vf = lambda t: 1 - 0.25 * math.sin(1.5 * t)            # noqa: E731
vdf = lambda t: -0.375 * math.cos(1.5 * t)             # noqa: E731

for label, s in (("free drop", Setup(cone, N, mass=5.0, g=9.81)),
                 ("prescribed", Setup(cone, N, vfun=vf, vdfun=vdf))):
    A = FormA(s)
    A.run(np.array([0.6]))
    a = 0.6
    y = A.impact_sol.sol(a)
    b, p, t = y[:N], y[N:2 * N], y[2 * N]
    Q, dQ, S, f, M, e, ma, c = s.at(a)
    Minv = np.linalg.inv(M)
    u = Minv @ e
    bd, v = A.velocities(a, p, t)
    num, den = v - Q @ bd, 0.25 * PI + dQ @ b
    adot = num / den
    if s.free:
        meff = s.mu + ma - 2 * PI / s.gamma * e @ u
        G = Minv + 2 * PI / s.gamma * np.outer(u, u) / meff
        w = s.mu * s.gh * u / meff
        d_p = (-Minv @ Q + 2 * PI / s.gamma * (1 - Q @ u) * u / meff) / den
        d_t = s.mu * s.gh * (1 - Q @ u) / (meff * den)
    else:
        G = Minv
        w = s.vdfun(t) * u
        d_p = -Minv @ Q / den
        d_t = s.vdfun(t) * (1 - Q @ u) / den
    d_b = -(num / den**2) * dQ
    grad = np.concatenate([d_b, d_p, [d_t]])
    Phi = np.concatenate([bd, -s.Ka @ b - s.gs * s.P, [1.0]])
    L = np.zeros((2 * N + 1, 2 * N + 1))
    L[:N, N:2 * N] = G
    L[:N, 2 * N] = w
    L[N:2 * N, :N] = -s.Ka
    J = L / adot - np.outer(Phi / adot**2, grad)
    Jfd = np.empty_like(J)
    for k in range(2 * N + 1):
        hk = 1e-6 * max(1.0, abs(y[k]))
        yp, ym = y.copy(), y.copy()
        yp[k] += hk
        ym[k] -= hk
        Jfd[:, k] = (A.rhs_a(a, yp) - A.rhs_a(a, ym)) / (2 * hk)
    print(f"{label}: (M23) vs central differences: max |J - J_fd| / max |J| = "
          f"{np.abs(J - Jfd).max() / np.abs(J).max():.1e}")

    # kernel elimination
    rng = np.random.default_rng(1)
    r = rng.standard_normal(2 * N + 1) + 1j * rng.standard_normal(2 * N + 1)
    for sv in (3.0 + 0.0j, 2.0 + 5.0j):
        x_direct = np.linalg.solve(sv * np.eye(2 * N + 1) - L / adot, r)
        Ginv = np.linalg.inv(G)
        r_b, r_p, r_t = r[:N], r[N:2 * N], r[2 * N]
        x_t = r_t / sv
        rb_t = r_b + w * x_t / adot
        x_b = np.linalg.solve(sv**2 * adot**2 * Ginv + s.Ka,
                              adot * r_p + sv * adot**2 * Ginv @ rb_t)
        x_p = adot * Ginv @ (sv * x_b - rb_t)
        x_red = np.concatenate([x_b, x_p, [x_t]])
        print(f"   s = {sv}: reduced elimination vs direct solve: "
              f"{np.abs(x_red - x_direct).max() / np.abs(x_direct).max():.1e}")
    if s.free:
        Mfree = M - 2 * PI / s.gamma * np.outer(e, e) / (s.mu + ma)
        print(f"   G^-1 = M_free (rank-one downdate of M): "
              f"{np.abs(np.linalg.inv(G) - Mfree).max() / np.abs(Mfree).max():.1e}; "
              f"M_free SPD: min eig {np.linalg.eigvalsh(Mfree).min():.3e}")

# (M17b): the SI form of the linear solve gives the same b'' and acc as (M16)
s = Setup(cone, N, mass=5.0, g=9.81)
A = FormA(s)
A.run(np.array([0.6]))
y = A.impact_sol.sol(0.6)
o = A.outputs(0.6, y[:N], y[N:2 * N], y[2 * N])
Q, dQ, S, f, M, e, ma, c = s.at(0.6)
rho, R = cone.rho, cone.R
Ms = cone.rho_s * cone.h * PI * R**2
V0, Tsc, Fsc = cone.V, cone.T_sc, cone.F_scale
num = o["v"] - Q @ o["bdot"]
rb = -s.Ka @ y[:N] - s.gs * s.P + s.gamma * o["adot"] * (2 * 0.36 / PI) * Q * num
Msi = np.zeros((N + 1, N + 1))
Msi[:N, :N] = 2 * Ms * M
Msi[:N, N] = Msi[N, :N] = 2 * PI * rho * R**3 * f - 2 * Ms * s.P
Msi[N, N] = 5.0 + 4 / 3 * rho * (0.6 * R)**3
rhs = np.concatenate([2 * Ms * rb * V0 / Tsc, [5.0 * 9.81 - 2 * PI * Fsc * 0.6 * o["B"]]])
x = np.linalg.solve(Msi, rhs)
err_b = np.abs(x[:N] - o["bddot"] * V0 / Tsc).max() / np.abs(x[:N]).max()
F_si = 2 * PI * Fsc * (0.6 * o["B"] + f @ o["bddot"]) + 4 / 3 * rho * (0.6 * R)**3 * x[N]
err_acc = abs(x[N] - o["vdot"] * V0 / Tsc) / abs(x[N])
print(f"(M17b) SI solve vs (M16): b'' {err_b:.1e}, acc {err_acc:.1e}"
      f" (acc = {x[N]:.4f} m/s2); F (M12b) = {F_si:.4f} N vs F~ F_sc = {o['F'] * Fsc:.4f} N")
