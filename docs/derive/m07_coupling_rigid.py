"""Issue 17: the added-mass instability of the explicit exchange of F and V, (M37)-(M41).

Part A (sympy): the linearised loop. Body M V' = -F; cone F = m acc + F_r, m locally
constant; the cone's acceleration is the slope of its input over the last step
(acc_n = (V_n - V_(n-1))/h: "linear between the last two values", and equally the
step-averaged force of a held input). Jacobi exchange (both sides use the other's output
at t_n) delays the loop by two steps, Gauss-Seidel by one:
    Jacobi:        D_(n+1) = -(m/M) D_(n-1)      =>  lambda^2 = -m/M,   |lambda| = sqrt(m/M)
    Gauss-Seidel:  D_(n+1) = -(m/M) D_n          =>  lambda   = -m/M
    corrected:     (M + m^) D_(n+1) = -(m - m^) D_(n-1)  =>  lambda^2 = -(m - m^)/(M + m^)
with D_n = V_n - V_(n-1). h does not appear: unstable for m/M > 1 at every step size.
With the rest of the force F_r = c V (the m_a' V term, c = dm_a/dt >= 0), the physical root
and the local error give the order of the corrected scheme.

Part B: a rigid-cone toy of the exchange (case 1 geometry, paper scales), plain and
corrected, with the closed form (M30)-(M31) as the monolithic reference.
"""

import math

import numpy as np
import sympy as sp

from common import table

# ------------------------------------------------------------------------- Part A
print("=" * 78)
print("Part A: amplification factors of the linearised exchange (sympy)")
print("=" * 78)
lam = sp.Symbol("lambda")
m, M, mh, kap = sp.symbols("m M mhat kappa", positive=True)
# V_n = lambda^n; D_n = V_n - V_(n-1)
jac = sp.numer(sp.together(M * (lam**2 - lam) + m * (1 - 1 / lam)))   # M D_{n+1} = -m D_{n-1}
print("Jacobi, plain:        M D_(n+1) = -m D_(n-1):", sp.factor(jac), "= 0;  roots",
      sp.solve(jac, lam))
gs = M * (lam**2 - lam) + m * (lam - 1)                                   # M D_{n+1} = -m D_n
print("Gauss-Seidel, plain:  M D_(n+1) = -m D_n:    ", sp.factor(gs), "= 0;  roots",
      sp.solve(gs, lam))
cor = sp.numer(sp.together((M + mh) * (lam**2 - lam) + (m - mh) * (1 - 1 / lam)))
print("Jacobi, corrected:    (M + m^) D_(n+1) = -(m - m^) D_(n-1): roots",
      [sp.simplify(r) for r in sp.solve(cor, lam)])


def root_near_one(poly, order=3):
    """lambda = 1 + c1 kappa + c2 kappa^2 + ... solving poly(lambda, kappa) = 0 order by order."""
    cs = sp.symbols(f"c1:{order + 1}")
    L = 1 + sum(c * kap**(i + 1) for i, c in enumerate(cs))
    ser = sp.expand(sp.series(poly.subs(lam, L), kap, 0, order + 2).removeO())
    sol = {}
    for i in range(1, order + 2):
        eq = ser.coeff(kap, i).subs(sol)
        free = [c for c in cs if c in eq.free_symbols and c not in sol]
        if free:
            sol[free[0]] = sp.solve(eq, free[0])[0]
    return sp.expand(L.subs(sol))


print("\ncorrected scheme with the rest force F_r = c V (the m_a' V term), kappa = h c/(M + m),"
      "\nexact decay per step exp(-kappa) =", sp.series(sp.exp(-kap), kap, 0, 4).removeO())
variants = {
    "F_r held, cone input held       ": lam**3 - lam**2 + kap * lam,
    "F_r held, cone input linear     ": lam**3 - lam**2 + kap * (2 * lam - 1),
    "F_r extrapolated to the mid-step,\n  cone input linear               ":
        lam**4 - lam**3 + kap * (6 * lam**2 - 5 * lam + 1) / 2,
}
for name, poly in variants.items():
    r = root_near_one(poly)
    err = sp.expand(sp.series(sp.exp(-kap), kap, 0, 4).removeO() - r)
    lead = sp.Poly(err, kap).terms()[-1]
    print(f"  {name}: physical root {r};  local error ~ {lead[1]} kappa^{lead[0][0]}"
          f"  -> order {lead[0][0] - 1}")
print("  (all spurious roots are O(kappa) or O(sqrt(kappa)) in size: stable for kappa small,"
      " i.e. h below\n   (M + m_a)/m_a', about the duration of the impact stage)")

# ------------------------------------------------------------------------- Part B
print()
print("=" * 78)
print("Part B: rigid-cone toy (paper scales: z in R sin(beta), t in T_sc, masses in rho R^3)")
print("=" * 78)
MA_R = 4.0 / 3.0                      # m_a(R) / (rho R^3)
ZR = math.pi / 4


def ma(z):
    return 4 / 3 * min(4 * z / math.pi, 1.0)**3


def dma(z):
    return 4 * (4 / math.pi)**3 * z * z if z < ZR else 0.0


def reference(mu, t):
    """closed form, g = 0: mu z + (64/(3 pi^3)) z^4 = mu t until z = pi/4, then v const."""
    from scipy.optimize import brentq
    kk = 64 / (3 * math.pi**3)
    tR = (mu * ZR + kk * ZR**4) / mu
    if t <= tR:
        z = brentq(lambda x: mu * x + kk * x**4 - mu * t, 0, 2 * ZR, xtol=1e-15)
        return mu / (mu + ma(z))
    return mu / (mu + MA_R)


def cosim(mu, h, scheme, t_end=3.0):
    """Jacobi exchange. Cone: its input V extrapolated linearly from its last two values (the
    slope is the acceleration it reports, acc); outputs F = m_a' V + m_a acc, F_rest = F -
    m_added acc, m_added = m_a(z_cone). Body: 'plain' M V' = -F (F held over the step);
    'corr1' (M + m_added) V' = -F_rest (both held); 'corr2' the same with F_rest and m_added
    extrapolated linearly from the last two exchanges to the middle of the step; 'mom' the
    momentum balance (M + m_added) V = M V0 with m_added extrapolated to the step's end."""
    n = int(round(t_end / h))
    v_body = 1.0
    zc = 0.0
    V_prev_in = V_in = 1.0                 # the cone's last two inputs
    F = Fr = 0.0
    mh = 0.0
    hist = []
    Fr_old, mh_old = 0.0, 0.0
    err = 0.0
    for k in range(n):
        t = k * h
        # exchange at t: the cone receives v_body, the body receives (F, Fr, mh)
        V_prev_in, V_in = V_in, v_body
        F_in, Fr_in, mh_in = F, Fr, mh
        # --- cone over [t, t+h]: V_c(s) = V_in + slope (s - t)
        slope = (V_in - V_prev_in) / h if k > 0 else 0.0
        zc_new = zc + h * V_in + 0.5 * slope * h * h
        Vc_end = V_in + slope * h
        mh_new = ma(zc_new)
        Fr_new = dma(zc_new) * Vc_end * Vc_end          # m_a' V = (dm_a/dz) V^2
        F_new = Fr_new + mh_new * slope
        # --- body over [t, t+h]
        if scheme == "plain":
            v_new = v_body - h * F_in / mu
        elif scheme == "corr1":
            v_new = v_body - h * Fr_in / (mu + mh_in)
        elif scheme == "mom":
            # momentum exchange: (M + m^) V = M V0 (+ M g t) - P_rest, P_rest = 0 for the rigid
            # cone; m^ extrapolated linearly from the last two exchanges to the step's end
            mh_end = mh_in + (mh_in - mh_old) if k > 0 else mh_in
            v_new = mu / (mu + mh_end)
        elif scheme == "corr2":
            # F_rest and m^ extrapolated linearly from the last two exchanges to the middle
            # of the step; the data of exchange k describe time t (lag removed by the cone's
            # extrapolated input)
            Fr_mid = Fr_in + 0.5 * (Fr_in - Fr_old)
            mh_mid = mh_in + 0.5 * (mh_in - mh_old)
            v_new = v_body - h * Fr_mid / (mu + mh_mid)
        else:
            raise ValueError(scheme)
        Fr_old, mh_old = Fr_in, mh_in
        zc, F, Fr, mh = zc_new, F_new, Fr_new, mh_new
        v_body = v_new
        if not math.isfinite(v_body) or abs(v_body) > 1e3:
            return math.inf, hist
        if k % max(1, n // 300) == 0 or k == n - 1:
            e = abs(v_body - reference(mu, t + h))
            err = max(err, e)
            hist.append((t + h, v_body, e))
    return err, hist


def t_star_ref(mu):
    return (mu * ZR + 64 / (3 * math.pi**3) * ZR**4) / mu


for sch in ("plain", "corr1", "corr2", "mom"):
    rows = []
    for ratio in (0.1, 0.5, 0.9, 1.1, 2.0, 100.0):
        mu = ratio * MA_R
        r = [f"{ratio:g}"]
        for h in (0.1, 0.01, 0.001):
            e, hist = cosim(mu, h, sch)
            if not math.isfinite(e):
                r += ["div", "div", "div"]
                continue
            ts = t_star_ref(mu)
            e_imp = max(x[2] for x in hist if x[0] <= 0.95 * ts)
            r += [f"{e_imp:.1e}", f"{e:.1e}", f"{hist[-1][2]:.1e}"]
        rows.append(tuple(r))
    hdr = ["M/m_a(R)"] + [f"{w} h={h:g}" for h in (0.1, 0.01, 0.001)
                          for w in ("impact", "max", "t=3")]
    print(f"\n{sch}: |V - V_ref|/V0: max over the impact stage (t < 0.95 t*), max over"
          " 0 < t < 3 T_sc, at t = 3 ('div': diverged)")
    print(table(rows, hdr))

# growth factor of the plain exchange in the penetration stage against sqrt(m_a(R)/M)
print("\nplain exchange, growth per step of |V_n - V_(n-1)| in the penetration stage:")
rows = []
for ratio in (0.8, 0.9, 0.95):
    mu = ratio * MA_R
    h = 0.01
    n = 300
    v_body, zc, Vp, Vi, F = 1.0, 0.0, 1.0, 1.0, 0.0
    D = []
    for k in range(n):
        Vp, Vi = Vi, v_body
        slope = (Vi - Vp) / h if k else 0.0
        zc += h * Vi + 0.5 * slope * h * h
        Fn = dma(zc) * (Vi + slope * h)**2 + ma(zc) * slope
        v_new = v_body - h * F / mu
        D.append(abs(v_new - v_body))
        v_body, F = v_new, Fn
        if D[-1] > 1e-3 and k * h > 1.2:
            break
    D = np.array(D)
    growth = (D[-1] / D[-21]) ** (1 / 20)      # 20 steps in the penetration stage
    rows.append((ratio, f"{growth:.6f}", f"{math.sqrt(1 / ratio):.6f}", len(D)))
print(table(rows, ["M/m_a(R)", "measured", "sqrt(m_a/M) (M38)", "steps run"]))

# smallest stable mass ratio of the plain exchange at each step size
print("\nsmallest M/m_a(R) at which the plain exchange stays bounded over 3 T_sc:")
rows = []
for h in (0.1, 0.03, 0.01, 0.003, 0.001):
    lo, hi = 0.3, 1.5
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        e, _ = cosim(mid * MA_R, h, "plain")
        if math.isfinite(e):
            hi = mid
        else:
            lo = mid
    rows.append((h, f"{hi:.4f}"))
print(table(rows, ["h / T_sc", "bound"]))
print("(bounded but oscillating just above 1 - sqrt(m/M) close to 1 grows slowly; a"
      " 3 T_sc run with few steps\n tolerates ratios a little below 1 before 'diverging')")
