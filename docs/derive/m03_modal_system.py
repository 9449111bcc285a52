"""The modal equations with motion, (M6)-(M24), checked along integrated trajectories.

Case 1 (Scolan's aluminium cone), N = 12, two motions:
  * prescribed speed v(t) = 1 - 0.25 sin(1.5 t) (the body slows down by 25 % and speeds up),
  * free drop, M = 5 kg, g = 9.81 m/s^2 (shell weight included, g_s = g).
Two independent integrations (common.py):
  Form A: in a, state (b, p, t), p = q - v P, (b', v) from ONE solve with the bordered
          matrix (M21); the impact stage ends at a = 1 exactly; then in t.
  Form B: in t, state (b, q, z, v), a from the Wagner condition (M8) by root-finding,
          (b'', v') from the bordered system (M16), q' from (M7); event at a = 1.
Checks: A against B (a, b, v, z, F at the same times); b'' (M13/M16) against a central
difference of b'(t); v' against a central difference of v(t); F (M12) against the
derivative of the fluid momentum m_a v + 2 pi f.b' (M12); the body equation (M15) with a
central difference of P_e; the impulse balance (M34) with the force integrated in time.
"""

import math

import numpy as np
from scipy.integrate import quad

from common import Cone, FormA, FormB, Setup, table

cone = Cone.case1()
N = 12


def prescribed():
    vf = lambda t: 1 - 0.25 * math.sin(1.5 * t)          # noqa: E731
    vdf = lambda t: -0.375 * math.cos(1.5 * t)           # noqa: E731
    return Setup(cone, N, vfun=vf, vdfun=vdf)


def free():
    return Setup(cone, N, mass=5.0, g=9.81)


for label, make in (("prescribed v(t) = 1 - 0.25 sin 1.5t", prescribed),
                    ("free drop M = 5 kg, g = 9.81", free)):
    s = make()
    print("=" * 78)
    print(label, f"(mu = {s.mu:.5g}, g^ = {s.gh:.4e}, g_s^ = {s.gs:.4e})")
    print("=" * 78)
    A = FormA(s)
    a_out = np.array([0.2, 0.5, 0.8, 0.95])
    outA, tstarA = A.run(a_out)
    t_pen = np.array([tstarA + 0.3, tstarA + 1.0, tstarA + 2.0])
    outA, tstarA = A.run(a_out, t_pen)
    B = FormB(s)
    t_cmp = np.array([o["t"] for o in outA])
    outB, tstarB = B.run(t_pen[-1] + 1e-9, t_cmp)
    print(f"t* (a = 1): form A {tstarA:.12f}, form B {tstarB:.12f}, diff {tstarA - tstarB:.1e}")
    rows = []
    for oa, ob in zip(outA, outB, strict=True):
        db = np.abs(oa["bdot"] - ob["bdot"]).max() / np.abs(ob["bdot"]).max()
        rows.append((f"{oa['t']:.4f}", f"{oa['a']:.3f}", f"{ob['a']:.9f}",
                     f"{oa['z'] - ob['z']:.1e}", f"{oa['v']:.9f}", f"{oa['v'] - ob['v']:.1e}",
                     f"{db:.1e}", f"{ob['F']:.8f}", f"{(oa['F'] - ob['F']) / ob['F']:.1e}"))
    print("form A (a-integration, momentum state) against form B (t-integration, body frame):")
    print(table(rows, ["t", "a (A)", "a (B)", "dz", "v", "dv", "rel db'", "F (B)", "rel dF"]))

    # finite-difference checks on form B's dense output (impact stage and penetration stage)
    rows = []
    for t in (0.3, 0.7, tstarB + 0.5):
        so = [x for x in B.sols if x[0] <= t <= x[1]][0][2]
        dt = 1e-5
        op, om, o0 = (B.state_parts(tt, so.sol(tt)) for tt in (t + dt, t - dt, t))
        fd_bdd = (op["bdot"] - om["bdot"]) / (2 * dt)
        fd_vd = (op["v"] - om["v"]) / (2 * dt)
        fd_F = (op["Pf"] - om["Pf"]) / (2 * dt)
        fd_Pe = (op["Pe"] - om["Pe"]) / (2 * dt)
        body = (s.mu * o0["vdot"] + fd_Pe + o0["F"] - s.mu * s.gh) if s.free else float("nan")
        rows.append((f"{t:.4f}", f"{o0['a']:.4f}",
                     f"{np.abs(fd_bdd - o0['bddot']).max() / np.abs(o0['bddot']).max():.1e}",
                     f"{fd_vd - o0['vdot']:.1e}", f"{o0['vdot']:.6f}",
                     f"{(fd_F - o0['F']) / o0['F']:.1e}",
                     f"{body / o0['F']:.1e}" if s.free else "-"))
    print("\ncentral differences (step 1e-5) of the integrated solution against the closed forms:")
    print(table(rows, ["t", "a", "b'' (M13)", "v' - FD", "v'", "F vs d/dt P_f",
                       "body eq (M15)/F"]))

    # impulse balance (M34): mu (v - 1) + p_e(t) + int_0^t F dt = mu g^ t  (free drop)
    if s.free:
        rows = []

        def at_t(t, B=B):
            so = [x for x in B.sols if x[0] <= t <= x[1]][0][2]
            return B.state_parts(t, so.sol(t))

        def Ff(t):
            return at_t(t)["F"]
        for t in (0.5, tstarB, tstarB + 1.0, tstarB + 2.0):
            pieces = [(0.0, min(t, tstarB))] + ([(tstarB, t)] if t > tstarB else [])
            impulse = sum(quad(Ff, lo, hi, limit=200, epsabs=1e-13, epsrel=1e-12)[0]
                          for lo, hi in pieces if hi > lo)
            o = at_t(t)
            lhs = s.mu * (o["v"] - 1) + o["Pe"] + impulse
            rows.append((f"{t:.5f}", f"{o['v']:.8f}", f"{o['Pe']:.3e}", f"{impulse:.8f}",
                         f"{lhs:.10f}", f"{s.mu * s.gh * t:.10f}",
                         f"{(lhs - s.mu * s.gh * t) / impulse:.1e}"))
        print("\nimpulse balance (M34): mu (v - 1) + p_e + int_0^t F dt = mu g^ t, with the force"
              " (M12)\nintegrated by adaptive quadrature (form B):")
        print(table(rows, ["t", "v", "p_e", "int F dt", "lhs", "mu g^ t", "rel. diff"]))
    print()
