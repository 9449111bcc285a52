"""Energy balance of the entry with motion (M36): an independent check of the coupling terms.

The kinetic energy of body + shell + liquid, written from the absolute velocities (shell
element V - w_t, liquid (rho/2) int phi phi_z dS), is T = (1/2) X^T MM(a) X, X = (b', v), with
exactly the bordered matrix MM of (M17) that the body-frame derivation (d'Alembert load +
P_e) produced. With the strain energy U = (pi/(alpha gamma)) b^T K b and the potential of
gravity -mu g^ z + (2 pi/gamma) g_s^ P.b, the equations (M13)-(M16) give
    dE/dt = -2 a^2 a' (v - Q.b')^2   (impact stage: energy carried into the jets),
    dE/dt = 0                        (penetration stage),
which reduces to -(1/2) m_a' v^2 for the rigid cone. Checked along form A's solution for the
free drop of case 1 (M = 5 kg, g = 9.81, N = 12): the energy lost between two wetted radii
against the quadrature of the jet flux, int 2 a^2 (v - Q.b')^2 da; and the constancy of E in
the penetration stage. A sign error in the d'Alembert term or in P_e breaks both.
"""

import math

import numpy as np

from common import Cone, FormA, Setup, table

cone = Cone.case1()
N = 12
s = Setup(cone, N, mass=5.0, g=9.81)
A = FormA(s)
_, tstar = A.run(np.array([0.5]), t_pen=np.array([1.5, 3.0]))


def energy(a, b, p, t, z):
    bd, v = A.velocities(a, p, t)
    X = np.concatenate([bd, [v]])
    T = 0.5 * X @ s.bordered(a) @ X
    U = math.pi / (s.alpha * s.gamma) * b @ s.K @ b
    G = -s.mu * s.gh * z + 2 * math.pi / s.gamma * s.gs * (s.P @ b)
    return T + U + G, v, bd


def state_a(a):
    y = A.impact_sol.sol(a)
    b, p, t = y[:N], y[N:2 * N], y[2 * N]
    z = 0.25 * math.pi * a + b @ s.at(a)[0]
    return b, p, t, z


def flux(a):
    b, p, t, z = state_a(a)
    bd, v = A.velocities(a, p, t)
    return 2 * a * a * (v - s.at(a)[0] @ bd) ** 2


rows = []
g_a, g_w = np.polynomial.legendre.leggauss(40)
for a1, a2 in ((0.0, 0.3), (0.3, 0.6), (0.6, 0.9), (0.9, 1.0)):
    E1 = energy(a1, *state_a(a1))[0]
    E2 = energy(a2, *state_a(a2))[0]
    # composite Gauss over 8 panels
    loss = 0.0
    for lo, hi in zip(np.linspace(a1, a2, 9)[:-1], np.linspace(a1, a2, 9)[1:], strict=True):
        xs = 0.5 * (hi - lo) * (g_a + 1) + lo
        loss += 0.5 * (hi - lo) * sum(w * flux(x) for x, w in zip(xs, g_w, strict=True))
    rows.append((f"{a1}-{a2}", f"{E1:.10f}", f"{E2:.10f}", f"{E1 - E2:.10f}", f"{loss:.10f}",
                 f"{(E1 - E2 - loss) / loss:.1e}"))
print("impact stage: E(a1) - E(a2) against int_a1^a2 2 a^2 (v - Q.b')^2 da (energy in units"
      " rho R^3 V0^2)")
print(table(rows, ["a1-a2", "E(a1)", "E(a2)", "loss", "jet flux integral", "rel diff"]))

rows = []
E0 = None
for t in np.linspace(tstar, 3.0, 7):
    y = A.pen_sol.sol(t)
    E, v, bd = energy(1.0, y[:N], y[N:2 * N], t, y[2 * N])
    E0 = E if E0 is None else E0
    rows.append((f"{t:.4f}", f"{v:.8f}", f"{E:.12f}", f"{(E - E0) / E0:.1e}"))
print("\npenetration stage: E(t) constant")
print(table(rows, ["t", "v", "E", "(E - E(t*))/E(t*)"]))

# the same with the d'Alembert term's sign flipped: the balance must fail
print("\ncontrol: the d'Alembert load with the wrong sign (q' = ... - v' P) breaks the balance:")
s_bad = Setup(cone, N, mass=5.0, g=0.0)


class WrongSign(FormA):
    """The d'Alembert load with the wrong sign, q' = -K b/alpha - v' P: then p = q + v P obeys
    the same p' as before and b' = M^-1 (q - gamma v f) = M^-1 (p - v (P + gamma f)); the
    body equation (M15) is unchanged."""

    def velocities(self, a, p, t):
        ss = self.s
        Q, dQ, S, f, M, e, ma, c = ss.at(a)
        N_ = ss.N
        Amat = ss.bordered(a).copy()
        # b-row: (2pi/gamma) M b' + 2 pi (P/gamma + f) v = (2pi/gamma) p
        Amat[:N_, N_] = 2 * PI_ * (ss.P / ss.gamma + f)
        x = np.linalg.solve(Amat, np.concatenate([2 * PI_ / ss.gamma * p, [self.Pi(t)]]))
        return x[:-1], x[-1]

    def p_contact(self):
        return self.vc * self.s.P                   # q = 0 at contact: p = q + v P


PI_ = math.pi
Aw = WrongSign(s_bad)
s = s_bad
A = Aw
_, tstar = Aw.run(np.array([0.5]), t_pen=np.array([1.5, 3.0]))
rows = []
E0 = None
for t in np.linspace(tstar, 3.0, 4):
    y = Aw.pen_sol.sol(t)
    E, v, bd = energy(1.0, y[:N], y[N:2 * N], t, y[2 * N])
    E0 = E if E0 is None else E0
    rows.append((f"{t:.4f}", f"{E:.10f}", f"{(E - E0) / E0:.1e}"))
print(table(rows, ["t", "E", "(E - E(t*))/E(t*)"]))
