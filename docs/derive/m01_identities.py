"""Checks of the scalings and identities behind (M1)-(M14) of docs/physics_motion_draft.md.

1. sympy: the scales (d'Alembert load alpha v', gravity alpha g^, force scale rho R^3 V0/T_sc),
   the rigid-disc integrals (int phi_0 r dr, added mass 4 rho a^3/3 both from the pressure and
   from the kinetic energy), the mode-0 extension S_00' = (2/pi) a^2 Q_0^2, and the identity
   F = d/dt(m_a v + 2 pi f.b') (M12) with f' = -(2/pi) a^2 Q.
2. numbers from the production tables: f' = -(2/pi) a^2 Q by finite differences, the
   reciprocity int_0^a phi_n r dr = -f_n(a) by quadrature of phi_n (3.13), the moments
   P_n = int_0^1 psi_n r dr (closed form of _psi_moments) against Gauss quadrature, Bessel's
   inequality 2 sum P_n^2 < 1, and the positive definiteness of the bordered matrix (M17).
"""

import math

import numpy as np
import sympy as sp

from common import Cone, Setup, table

print("=" * 78)
print("1. symbolic checks (sympy)")
print("=" * 78)

rho, rhos, h, R, V0, beta, D, E, nu, g = sp.symbols(
    "rho rho_s h R V_0 beta D E nu g", positive=True)
Tsc = R * sp.sin(beta) / V0
alpha = rhos * h * R**4 / (D * Tsc**2)
alpha_paper = 12 * (1 - nu**2) * (V0 * R / (sp.sqrt(E / rhos) * h * sp.sin(beta)))**2
print("alpha = rho_s h R^4/(D T_sc^2) equals (2.16a):",
      sp.simplify(alpha.subs(D, E * h**3 / (12 * (1 - nu**2))) - alpha_paper) == 0)
# shell equation multiplied by R^4/(D V0 T_sc): each load -> its dimensionless form
scale = R**4 / (D * V0 * Tsc)
vdot = sp.Symbol("vdot")
dalembert = sp.simplify(rhos * h * (V0 / Tsc * vdot) * scale / alpha)
gravity = sp.simplify(rhos * h * g * scale / (alpha * g * Tsc / V0))
pressure = sp.simplify(rho * V0**2 / sp.sin(beta) * scale / (alpha * rho * R / (rhos * h)))
print("rho_s h dV/dt  ->  alpha * v'     (ratio 1):", dalembert / vdot)
print("rho_s h g      ->  alpha * g^, g^ = g T_sc/V0 (ratio 1):", gravity)
print("p              ->  alpha gamma p~  (ratio 1):", pressure)
print("force scale rho V0^2 R^2/sin(beta) = rho R^3 V0/T_sc:",
      sp.simplify(rho * V0**2 * R**2 / sp.sin(beta) - rho * R**3 * V0 / Tsc) == 0)
print("acceleration scale V0/T_sc = V0^2/(R sin beta):",
      sp.simplify(V0 / Tsc - V0**2 / (R * sp.sin(beta))) == 0)

a, r = sp.symbols("a r", positive=True)
phi0 = -2 / sp.pi * sp.sqrt(a**2 - r**2)
I0 = sp.integrate(phi0 * r, (r, 0, a))
print("int_0^a phi_0 r dr =", sp.simplify(I0), " (expect -2 a^3/(3 pi))")
S00 = sp.integrate(phi0 * (-1) * r, (r, 0, a))
print("2 pi S_00 = 2 pi int phi_0 psi_0 r dr =", sp.simplify(2 * sp.pi * S00),
      " (dimensionless added mass 4 a^3/3)")
print("S_00'(a) - (2/pi) a^2 Q_0^2 (Q_0 = -1):",
      sp.simplify(sp.diff(S00, a) - 2 / sp.pi * a**2))
# dimensional: p = -rho phi_t contains -rho V' phi0_unit; force up = int p dS
Vd, Vs = sp.symbols("Vdot V")
Fam = sp.integrate(-rho * Vd * phi0 * 2 * sp.pi * r, (r, 0, a))
print("added-mass force int(-rho V' phi_0) dS =", sp.simplify(Fam), " (4/3 rho a^3 V')")
KE = sp.integrate(rho / 2 * (Vs * phi0) * (-Vs) * 2 * sp.pi * r, (r, 0, a))
print("fluid kinetic energy (rho/2) int phi phi_z dS =", sp.simplify(KE),
      " (1/2 (4/3 rho a^3) V^2)")

# F = d/dt (m_a v + 2 pi f b')  with one mode: f(a), Q(a) with f' = -(2/pi) a^2 Q
t = sp.Symbol("t")
A = sp.Function("a")(t)
v = sp.Function("v")(t)
b = sp.Function("b")(t)
Qf = sp.Function("Q")
ff = sp.Function("f")
Pf = sp.Rational(4, 3) * A**3 * v + 2 * sp.pi * ff(A) * b.diff(t)
dPf = Pf.diff(t).subs(sp.Derivative(ff(A), A), -2 / sp.pi * A**2 * Qf(A))
dPf = dPf.replace(sp.Subs, lambda *args: sp.Subs(*args).doit()).doit()
dPf = dPf.subs(sp.Subs(sp.Derivative(ff(sp.Symbol("_xi_1")), sp.Symbol("_xi_1")),
                       sp.Symbol("_xi_1"), A), -2 / sp.pi * A**2 * Qf(A))
Bsing = 2 / sp.pi * A * A.diff(t) * (v - Qf(A) * b.diff(t))
Fform = 2 * sp.pi * (A * Bsing + ff(A) * b.diff(t, 2)) + sp.Rational(4, 3) * A**3 * v.diff(t)
resid = sp.simplify((dPf - Fform).subs(sp.Derivative(ff(A), t),
                                       -2 / sp.pi * A**2 * Qf(A) * A.diff(t)))
print("d/dt(m_a v + 2 pi f b') - [2 pi (a B + f b'') + m_a v'] =", resid)

print()
print("=" * 78)
print("2. numbers from the tables (N = 20, nu = 0.3)")
print("=" * 78)
s1 = Setup(Cone.case1(), 20, mass=5.0)
H = s1.hydro
rows = []
for aa in (0.1, 0.3, 0.5, 0.7, 0.9, 0.99):
    dh = 1e-5
    fd = (H.f(aa + dh) - H.f(aa - dh)) / (2 * dh)
    ex = -2 / math.pi * aa**2 * H.Q(aa)
    rows.append((aa, f"{np.abs(fd - ex).max() / np.abs(ex).max():.1e}"))
print("f'(a) = -(2/pi) a^2 Q(a) (3.36), relative max error of the central difference:")
print(table(rows, ["a", "rel.err"]))

rows = []
for aa in (0.2, 0.5, 0.8, 1.0):
    # int_0^a phi_n(r,0,a) r dr by Gauss on r = a sin(th): r dr = a^2 sin cos dth
    th, w = np.polynomial.legendre.leggauss(200)
    th = 0.25 * math.pi * (th + 1)
    w = 0.25 * math.pi * w
    rr = aa * np.sin(th)
    phi = H.phi(rr, aa, n_quad=200)                 # rows phi_0..phi_N
    integ = (phi * (aa**2 * np.sin(th) * np.cos(th) * w)).sum(axis=1)
    err_n = np.abs(integ[1:] + H.f(aa)).max() / np.abs(H.f(aa)).max()
    err_0 = abs(integ[0] + 2 * aa**3 / (3 * math.pi)) / (2 * aa**3 / (3 * math.pi))
    rows.append((aa, f"{err_n:.1e}", f"{err_0:.1e}"))
print("\nreciprocity int_0^a phi_n r dr = -f_n(a) and int phi_0 r dr = -2a^3/(3 pi):")
print(table(rows, ["a", "rel.err n>=1", "rel.err n=0"]))

r_q, w_q = s1.tables.modes.radial_rule()
P_quad = (s1.tables.modes.psi(r_q) * (r_q * w_q)).sum(axis=1)
print("\nP_n = int_0^1 psi_n r dr: closed form (Bessel integrals) vs Gauss quadrature: "
      f"max abs diff {np.abs(P_quad - s1.P).max():.1e}")
print("P_1..P_6 =", np.array2string(s1.P[:6], precision=6))
for N in (8, 12, 20, 40):
    sN = Setup(Cone.case1(), N)
    print(f"Bessel: 2 sum_(n<=N) P_n^2 = {2 * np.sum(sN.P**2):.6f} for N = {N} (< 1: the "
          "modes carry that fraction of the shell's rigid mass)")

print("\nbordered matrix (M17): smallest eigenvalue over 0 <= a <= 1, and the Schur")
print("complement m_eff = mu + m_a - (2 pi/gamma) e^T M^-1 e (the body's effective inertia)")
rows = []
for name, cone, mass in (("case 1", Cone.case1(), 5.0), ("case 2", Cone.case2(), 1333.3),
                         ("case 1", Cone.case1(), 0.2085 * 0.97)):
    s = Setup(cone, 20, mass=mass)
    lo = math.inf
    for aa in np.linspace(0, 1, 101):
        lo = min(lo, np.linalg.eigvalsh(s.bordered(aa)).min())
    Q, dQ, S, f, M, e, ma, c = s.at(1.0)
    meff = s.mu + ma - 2 * math.pi / s.gamma * e @ np.linalg.solve(M, e)
    Ms = math.pi / s.gamma
    rows.append((name, f"{mass:g}", f"{s.mu:.5g}", f"{Ms:.5g}", f"{lo:.3e}", f"{meff:.5g}",
                 f"{s.mu + ma:.5g}"))
print(table(rows, ["case", "M [kg]", "mu=M/rhoR^3", "M_s/rhoR^3", "min eig", "m_eff(a=1)",
                   "mu+m_a(1)"]))
print("(third row: a body 3 % lighter than its own shell: still SPD because 2 sum P^2 < 1 at"
      " N = 20,\n but physically meaningless; require M > M_s = rho_s h pi R^2)")
