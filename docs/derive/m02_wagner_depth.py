"""The Wagner condition with a variable speed, (M8): a = (4/pi)(z - b.Q(a)), z = int v dt.

Independent check, from the flow itself: the free-surface elevation at the contact line,
    eta(a(t), t) = int_0^t phi_z(a(t), 0, tau) dtau,
computed by quadrature over the whole history of the flow, must equal the elevation of the
body there, -z(t) + a(t) + w(a(t), t) (flat-disc geometry, unit slope in the paper's scales).
The flow outside the disc is the superposition of disc potentials (draft, (M8a)):
    phi_z(r > a, 0, tau) = sum_{n>=0} b_n'(tau) G_n(r; a(tau)),
    G_n(r; a) = -(2/pi) int_0^a Q_n(xi) xi^2 (r^2 - xi^2)^(-3/2) dxi,
with the rigid motion as the mode 0: psi_0 = -1, Q_0 = -1, b_0 = z, b_0' = v (the speed).

Histories: v(t) = 1 + 0.5 sin 2t + 0.3 t (speed varying by a factor 2), a test deflection
w = b_A(t) r^2 (Q_A = 2 xi^2 / 3) and the first plate mode b_1(t) psi_1 (Q_1 from the tables).
If (M8) holds with z = int v dt for arbitrary v(t), the two elevations agree to quadrature
accuracy; replacing z by t v(t) (the constant-speed formula) visibly fails.
"""

import math

import numpy as np
from scipy import optimize

from common import Setup, Cone, table

s = Setup(Cone.case1(), 4)
H = s.hydro
psi1 = lambda r: float(s.tables.modes.psi(np.array([r]))[0, 0])   # noqa: E731


def v(t):
    return 1 + 0.5 * np.sin(2 * t) + 0.3 * t


def z(t):
    return t + 0.25 * (1 - np.cos(2 * t)) + 0.15 * t**2


def bA(t):
    return 0.05 * np.sin(3 * t) * t**2


def bAd(t):
    return 0.05 * (3 * np.cos(3 * t) * t**2 + 2 * t * np.sin(3 * t))


def b1(t):
    return 0.08 * t**2


def b1d(t):
    return 0.16 * t


def QA(x):
    return 2 / 3 * x**2


def dQA(x):
    return 4 / 3 * x


def Q1(x):
    return H.Q(np.asarray(x, float))[..., 0]


def dQ1(x):
    return H.dQ(np.asarray(x, float))[..., 0]


def wetted(t):
    g = lambda a: a - 4 / math.pi * (z(t) - bA(t) * QA(a) - b1(t) * float(Q1(a)))  # noqa
    return optimize.brentq(g, 0.0, 2.0, xtol=1e-15)


th_nodes, th_w = np.polynomial.legendre.leggauss(80)


def G(r, a, Q, dQ):
    """G(r; a) = -(2/pi) [Q(a) a / sqrt(r^2 - a^2) - int_0^a (xi Q' + Q) / sqrt(r^2-xi^2)]
    (integrated by parts; xi = r sin(phi) removes the square root)."""
    ph_max = math.asin(min(a / r, 1.0))
    ph = 0.5 * ph_max * (th_nodes + 1)
    xi = r * np.sin(ph)
    reg = 0.5 * ph_max * np.sum(th_w * (xi * dQ(xi) + Q(xi)))
    return -(2 / math.pi) * (Q(a) * a / math.sqrt(r * r - a * a) - reg)


def Q0(x):
    return -np.ones_like(np.asarray(x, float))


def dQ0(x):
    return np.zeros_like(np.asarray(x, float))


u_nodes, u_w = np.polynomial.legendre.leggauss(160)


def eta_at_contact(t):
    """int_0^t phi_z(a(t), 0, tau) dtau with tau = t (1 - u^2): the 1/sqrt(t - tau) of the
    contact-line singularity becomes regular in u."""
    A = wetted(t)
    u = 0.5 * (u_nodes + 1)
    wq = 0.5 * u_w
    total = 0.0
    for uk, wk in zip(u, wq, strict=True):
        tau = t * (1 - uk * uk)
        if tau <= 0:
            continue
        a_tau = wetted(tau)
        phz = (v(tau) * G(A, a_tau, Q0, dQ0) + bAd(tau) * G(A, a_tau, QA, dQA)
               + b1d(tau) * G(A, a_tau, lambda x: Q1(x), lambda x: dQ1(x)))
        total += wk * phz * 2 * t * uk
    return A, total


rows = []
worst = 0.0
for t in (0.1, 0.25, 0.4, 0.52):
    A, eta = eta_at_contact(t)
    body = -z(t) + A + bA(t) * A**2 + b1(t) * psi1(A)
    # the constant-speed formula misread with the instantaneous speed: a = (4/pi)(t v - b.Q)
    g_bad = lambda a: a - 4 / math.pi * (t * v(t) - bA(t) * QA(a) - b1(t) * float(Q1(a)))  # noqa
    A_bad = optimize.brentq(g_bad, 0.0, 3.0)
    worst = max(worst, abs(eta - body))
    rows.append((t, f"{v(t):.4f}", f"{z(t):.5f}", f"{A:.6f}", f"{A_bad:.6f}", f"{eta:.10f}",
                 f"{body:.10f}", f"{eta - body:.1e}"))
print("Wagner condition with variable speed: free-surface elevation at r = a(t) from the flow")
print("history vs the body's elevation there (a from (M8) with z = int v dt)")
print(table(rows, ["t", "v(t)", "z(t)", "a (M8)", "a(t v)", "eta(a,t) flow",
                   "body -z+a+w(a)", "difference"]))
print(f"largest difference {worst:.1e}")

# monotonic a(t) on the interval (the contact line advances): required by the construction
ts = np.linspace(1e-3, 0.52, 200)
aa = np.array([wetted(t) for t in ts])
print("a(t) increasing and < 1 on [0, 0.52]:", bool(np.all(np.diff(aa) > 0) and aa.max() < 1))

# (M9): a' = (v - Q.b') / (pi/4 + Q'.b) against a central difference of a(t)
rows = []
for t in (0.1, 0.3, 0.5):
    A = wetted(t)
    num = v(t) - (bAd(t) * QA(A) + b1d(t) * float(Q1(A)))
    den = math.pi / 4 + bA(t) * dQA(A) + b1(t) * float(dQ1(A))
    dt = 1e-5
    fd = (wetted(t + dt) - wetted(t - dt)) / (2 * dt)
    rows.append((t, f"{num / den:.10f}", f"{fd:.10f}", f"{num / den - fd:.1e}"))
print("\n(M9) da/dt = (v - Q.b')/(pi/4 + Q'.b) against a central difference of a(t):")
print(table(rows, ["t", "(M9)", "central diff", "difference"]))
