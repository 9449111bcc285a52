"""The motion of the cone (docs/physics.md, "Entry motion", (M1)-(M19)): constant speed (the
paper), a prescribed speed V(t), or a free drop of a body of mass M under gravity.

The paper's scales stay those of the reference speed V0 = cone.V: time T_sc = R sin(beta)/V0,
speed V0, depth R sin(beta); v = V/V0, z = depth of the vertex below the undisturbed surface
(negative before contact), G = g T_sc / V0, mu = M / (rho R^3).

The public classes hold SI inputs; `bind(cone, z0)` gives the dimensionless `BoundMotion`
the solver integrates with:
* "constant": v = 1, no extra unknown (the paper; the solver's path is unchanged);
* "prescribed": v(t), v'(t) and the depth Z(t) = int v from a piecewise polynomial in t (a
  cubic spline of the samples, or cubic Hermite pieces of a callable, built as far as the
  solver asks);
* "free": v is an unknown of the equations; the body equation is (M14).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core import statedata
from ..core.checks import check_finite_positive, check_real, real_array

__all__ = ["Motion", "ConstantSpeed", "PrescribedSpeed", "FreeDrop", "InputSpeed",
           "BoundMotion", "MotionError"]


class MotionError(ValueError):
    """The motion cannot give what the solver needs (e.g. past its last sample)."""


class Motion:
    """Base of the entry motions; `bind` makes the dimensionless form for one cone."""

    kind = "constant"

    def bind(self, cone, z0: float = 0.0) -> "BoundMotion":
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantSpeed(Motion):
    """The paper's motion: the cone enters at the constant speed cone.V."""

    kind = "constant"

    def bind(self, cone, z0: float = 0.0) -> "BoundMotion":
        return BoundMotion(self, cone, z0)


@dataclass(frozen=True)
class FreeDrop(Motion):
    """A free drop: the whole body (frame and shell) of mass `mass` [kg] falls under gravity
    `g` [m/s2] and the water decelerates it; its speed at t = 0 is cone.V."""

    mass: float
    """mass of the whole body, frame and shell [kg], > 0"""
    g: float = 9.81
    """gravity [m/s2], >= 0"""

    kind = "free"

    def __post_init__(self):
        object.__setattr__(self, "mass", check_finite_positive("mass", self.mass, "kg"))
        g = check_real("g", self.g, ">= 0 m/s2")
        if not (math.isfinite(g) and g >= 0.0):
            raise ValueError(f"g must be finite and >= 0 m/s2, got {self.g!r}")
        object.__setattr__(self, "g", g)

    def bind(self, cone, z0: float = 0.0) -> "BoundMotion":
        m = BoundMotion(self, cone, z0)
        m.mu = self.mass / (cone.rho * cone.R**3)
        m.G = self.g * cone.T_sc / cone.V
        shell = cone.rho_s * cone.h * math.pi * cone.R**2
        if self.mass <= shell:
            raise ValueError(f"mass must exceed the shell's own mass rho_s h pi R^2 = "
                             f"{shell:.6g} kg (the body is frame and shell), got "
                             f"{self.mass!r} kg")
        if m.G > 0:
            m.t_contact = (math.sqrt(1.0 + 2.0 * m.G * m.z0) - 1.0) / m.G
        else:
            m.t_contact = m.z0
        m.v_contact = 1.0 + m.G * m.t_contact
        m.gs = m.G
        return m


class PrescribedSpeed(Motion):
    """A prescribed speed V(t) [m/s] (downward positive): samples `t` [s] and `V` [m/s]
    interpolated by a cubic spline (smooth with its derivative), or a callable `V(t)` with
    an optional derivative `dVdt(t)` [m/s2] (central differences otherwise), sampled in
    cubic Hermite pieces of `step` [s] (default T_sc / 200) as far as the solver asks.

    The samples must cover the run: asking past the last one is an error. Before contact
    the body follows the prescribed speed and the shell is at rest relative to it."""

    kind = "prescribed"

    def __init__(self, t=None, V=None, dVdt=None, step: float | None = None):
        if callable(t) and V is None:
            t, V = None, t
        self.step = None if step is None else check_finite_positive("step", step, "s")
        if callable(V):
            if t is not None:
                raise TypeError("PrescribedSpeed takes samples (t, V) or a callable V(t), "
                                "not both")
            if dVdt is not None and not callable(dVdt):
                raise TypeError("dVdt must be a callable dVdt(t) [m/s2] or None")
            self.function, self.derivative, self.samples = V, dVdt, None
            return
        if t is None or V is None:
            raise TypeError("PrescribedSpeed needs the samples t [s] and V [m/s], or a "
                            "callable V(t)")
        t = real_array("t", t, "(sample times in s)")
        V = real_array("V", V, "(speeds in m/s)")
        if t.ndim != 1 or V.shape != t.shape or len(t) < 2:
            raise ValueError(f"t and V must be 1-D arrays of the same length >= 2, got shapes "
                             f"{t.shape} and {V.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(V))):
            raise ValueError("t and V must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("t must increase strictly")
        if t[0] > 0:
            raise ValueError(f"the samples must start at t <= 0 s, got t[0] = {t[0]!r} s")
        if dVdt is not None:
            raise TypeError("dVdt goes with a callable V(t); samples are differentiated by "
                            "their spline")
        self.samples = (t, V)
        self.function = self.derivative = None

    def bind(self, cone, z0: float = 0.0) -> "BoundMotion":
        m = BoundMotion(self, cone, z0)
        T, V0 = cone.T_sc, cone.V
        if self.samples is not None:
            from scipy.interpolate import CubicSpline
            t, V = self.samples
            # Extrapolated like an input's last interval, so that a step's stages may look
            # past the last sample; the solver stops its steps there (horizon) and refuses
            # output times beyond it.
            m.pieces = Pieces.from_ppoly(CubicSpline(t / T, V / V0, bc_type="not-a-knot"))
            m.pieces.extrapolate = True
        else:
            f, df = self.function, self.derivative
            h = (self.step if self.step is not None else T / 200.0) / T
            m.pieces = Pieces.growing(lambda tau: _call(f, "V", tau * T) / V0,
                                      None if df is None else
                                      (lambda tau: _call(df, "dVdt", tau * T) * T / V0), h)
        m.locate_contact()
        return m


def _call(fn, name, t):
    value = fn(t)
    value = check_real(f"{name}({t!r})", value)
    if not math.isfinite(value):
        raise MotionError(f"the prescribed {name}(t) is {value!r} at t = {t!r} s")
    return value


class InputSpeed(Motion):
    """The speed comes in from outside, one communication interval at a time (the FMU's
    `motion = input`): `BoundMotion.extend(t0, t1, V)` says the speed is V at t0 [s]; on
    [t0, t1] it goes on linearly with the slope of the last two values given (constant on
    the first interval). The speed is then continuous within an interval and jumps by
    O(h^2) between intervals (h the interval), where the momenta stay continuous (M20); the
    solver never steps past the last interval given."""

    kind = "prescribed"

    def bind(self, cone, z0: float = 0.0) -> "BoundMotion":
        m = BoundMotion(self, cone, z0)
        m.pieces = Pieces([0.0], np.zeros((0, 4)), extrapolate=True)
        m.last_input = None
        m.t_contact = 0.0 if m.z0 == 0.0 else None
        m.v_contact = None
        return m


# Pieces a restore appends one by one at most (more: all built again at once, in numpy).
_APPEND_AT_MOST = 64
_all = np.logical_and.reduce          # ndarray.all without its Python wrapper


@dataclass
class Pieces:
    """v(t) as a piecewise cubic in the local time s = t - t_i of each piece
    [t_i, t_{i+1}]: v = c0 + c1 s + c2 s^2 + c3 s^3 (dimensionless). The depth Z(t) = int_0^t
    v counts from t = 0; `grow` extends the pieces on demand."""

    breaks: list
    coef: np.ndarray                      # (pieces, 4): c0..c3
    grow: object = None                   # callable(t_end) adding pieces, or None
    Z_breaks: list = field(default_factory=list)
    extrapolate: bool = False             # evaluate the last piece past the end (input)
    version: int = 0                      # counts changes, for copies (the C kernel's)

    def __post_init__(self):
        self.coef = np.asarray(self.coef, dtype=float).reshape(-1, 4)
        self._refresh()

    # An input speed gains a piece every communication step, for the whole run: the pieces
    # live in buffers that double when full (coef a view of the first rows; the breaks and
    # Z at the breaks also as arrays for the searches), so that a step costs the same after
    # 40 000 steps as after 40 (a copy of every piece per step made a run quadratic:
    # 560 -> 1070 us per step from 2 000 to 6 000 steps, case 1, N = 12).
    def _buffers(self):
        n = len(self.breaks)
        cap = max(16, 2 * n)
        self._coef_buf = np.empty((cap, 4))
        self._coef_buf[:n - 1] = self.coef
        self._b_buf, self._Z_buf = np.empty(cap), np.empty(cap)
        self._b_buf[:n], self._Z_buf[:n] = self.breaks, self.Z_breaks
        self.coef = self._coef_buf[:n - 1]

    @property
    def break_array(self) -> np.ndarray:
        """The breaks as an array: a view of the buffer, to be read at once, never kept (the
        list converted would cost a run's length at every change)."""
        return self._b_buf[:len(self.breaks)]

    def _arrays(self):
        """The breaks and Z at the breaks as arrays (views of the buffers)."""
        return self.break_array, self._Z_buf[:len(self.breaks)]

    @staticmethod
    def _piece_integral(c0, c1, c2, c3, h):
        """int_0^h of a piece: the same IEEE operations on floats (append) and on arrays
        (_refresh, all pieces at once), so a restored run's Z is the grown one's bit for bit."""
        h2 = h * h
        return c0 * h + c1 * h2 / 2 + c2 * (h2 * h) / 3 + c3 * (h2 * h2) / 4

    def _refresh(self):
        """Z at the breaks (exact integrals of the cubics); the first break is Z = 0 at t = 0
        if the pieces start before 0 (the integral is shifted so that Z(0) = 0)."""
        b = np.asarray(self.breaks, dtype=float)
        c = self.coef
        inc = self._piece_integral(c[:, 0], c[:, 1], c[:, 2], c[:, 3], b[1:] - b[:-1])
        # np.cumsum adds in sequence, as append does one piece at a time
        self.Z_breaks = [0.0] + np.cumsum(inc).tolist()
        self._Z0 = 0.0
        self._buffers()
        if len(self.coef) and self.breaks[0] < 0.0 <= self.breaks[-1]:
            self._Z0 = self._integral(0.0)

    @classmethod
    def from_ppoly(cls, pp):
        c = pp.c[::-1].T                           # scipy: highest power first
        return cls([float(x) for x in pp.x], c)

    @classmethod
    def growing(cls, v, vdot, h):
        """Cubic Hermite pieces of length h from v(t) and v'(t) (central differences of v
        if vdot is None), added as far as asked."""
        def deriv(t):
            if vdot is not None:
                return vdot(t)
            d = 1e-4 * h
            return (v(t + d) - v(t - d)) / (2 * d)

        p = cls([0.0], np.zeros((0, 4)))

        def grow(t_end):
            while p.breaks[-1] <= t_end:
                t0 = p.breaks[-1]
                t1 = t0 + h
                y0, y1, d0, d1 = v(t0), v(t1), deriv(t0), deriv(t1)
                c2 = (3 * (y1 - y0) / h - 2 * d0 - d1) / h
                c3 = (d0 + d1 - 2 * (y1 - y0) / h) / h**2
                p.append(t1, [y0, d0, c2, c3])
        p.grow = grow
        return p

    def append(self, t_end: float, c) -> None:
        """One more piece up to t_end with coefficients c (c0..c3)."""
        if not t_end > self.breaks[-1]:
            raise MotionError(f"a piece must end after t = {self.breaks[-1]!r}")
        h = t_end - self.breaks[-1]
        c = np.asarray(c, dtype=float)
        Z = self.Z_breaks[-1] + self._piece_integral(float(c[0]), float(c[1]), float(c[2]),
                                                     float(c[3]), h)
        n = len(self.breaks)
        if n >= len(self._b_buf):
            self._buffers()
        self._coef_buf[n - 1] = c
        self._b_buf[n], self._Z_buf[n] = float(t_end), Z
        self.breaks.append(float(t_end))
        self.Z_breaks.append(Z)
        self.coef = self._coef_buf[:n]
        self.version += 1

    def assign(self, breaks, coef) -> None:
        """Replace the pieces in place (a restored state): every holder of this object (the
        penetration stage, the C kernel's copy) sees the new ones.

        The pieces shared with the present ones stay and the others are appended (append's
        additions are _refresh's running sum: the same Z to the bit): an iterating master
        restores a state one step old at every step, and building all the pieces again
        made a restore grow with the run (7.8 ms after 20 000 steps, 25 steps' worth)."""
        coef = np.asarray(coef, dtype=float).reshape(-1, 4)
        k = self.first_difference(breaks, coef) if self._Z0 == 0.0 else 0
        if k == 0 or len(coef) - k > _APPEND_AT_MOST:
            self.breaks = np.asarray(breaks, dtype=float).tolist()
            self.coef = coef.copy()
            self._refresh()
        else:
            del self.breaks[k + 1:], self.Z_breaks[k + 1:]
            self.coef = self._coef_buf[:k]
            for j in range(k, len(coef)):
                self.append(float(breaks[j + 1]), coef[j])
        self.version += 1

    def first_difference(self, breaks, coef) -> int:
        """The first piece whose end or coefficients differ between these pieces and the
        pieces (breaks, coef) (the number of pieces they share otherwise)."""
        n = min(len(self.coef), len(coef))
        b = self.break_array
        if len(breaks) and b[0] != breaks[0]:
            return 0
        b_old, b_new = b[1:n + 1], np.asarray(breaks[1:n + 1], dtype=float)
        c_old, c_new = self.coef[:n], np.asarray(coef)[:n]
        if _all(b_old == b_new, axis=None) and _all(c_old == c_new, axis=None):
            return n            # an iterating master's restore: one flat pass, no row sums
        return int(np.argmin((b_old == b_new) & (c_old == c_new).all(axis=1)))

    @property
    def end(self) -> float:
        return self.breaks[-1]

    def ensure(self, t: float) -> None:
        if len(self.coef) == 0 and self.extrapolate:
            raise MotionError("no speed has been given yet")
        if t > self.breaks[-1] or (len(self.coef) == 0 and self.grow is not None):
            if self.extrapolate:
                return
            if self.grow is None:
                raise MotionError(f"the prescribed speed is known up to t = "
                                  f"{float(self.breaks[-1])!r} (in units of T_sc), asked for "
                                  f"t = {float(t)!r}")
            self.grow(t)

    def index(self, t):
        t = np.asarray(t, dtype=float)
        self.ensure(float(np.max(t)) if t.size else 0.0)
        b = self._arrays()[0]
        return np.clip(np.searchsorted(b, t, side="right") - 1, 0, len(b) - 2)

    def values(self, t):
        """v, v', v'' and Z at the times t (arrays of t's shape)."""
        t = np.asarray(t, dtype=float)
        i = self.index(t)
        b, Z_b = self._arrays()
        s = t - b[i]
        c0, c1, c2, c3 = self.coef[i].T
        v = c0 + s * (c1 + s * (c2 + s * c3))
        vd = c1 + s * (2 * c2 + s * 3 * c3)
        vdd = 2 * c2 + 6 * c3 * s
        Z = Z_b[i] + s * (c0 + s * (c1 / 2 + s * (c2 / 3 + s * c3 / 4)))
        return v, vd, vdd, Z - self._Z0

    def _integral(self, t):
        i = int(self.index(t))
        s = t - self.breaks[i]
        c0, c1, c2, c3 = self.coef[i]
        return self.Z_breaks[i] + s * (c0 + s * (c1 / 2 + s * (c2 / 3 + s * c3 / 4)))


def depth_root(Z, target, lo, hi) -> float:
    """The end hi of the bracket [lo, hi] of Z(t) = target after 200 bisections (Z
    increasing): the first time the depth Z reaches the target, to the last bit."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if Z(mid) < target else (lo, mid)
    return hi


class BoundMotion:
    """A motion in the paper's scales for one cone (see the module docstring). Attributes:
    kind, z0 (the vertex's initial height / (R sin beta)), t_contact, v_contact, mu, G, gs
    and, for a prescribed speed, `pieces`.

    gs is the frame's acceleration at contact, dv/dt(t_c): the shell is taken at rest
    relative to the frame then and in equilibrium with its load, so that after contact it
    carries the d'Alembert load of the change alpha (v' - gs) (docs/physics.md (M5)). For a
    free drop gs = G: in free fall the shell's weight and its inertia cancel, as they do in
    the drop; at constant speed gs = 0, the paper. The static sag the shell had before
    contact is left out (4e-5 of the dynamic deflection of case 1)."""

    def __init__(self, motion: Motion, cone, z0: float):
        self.motion, self.kind = motion, motion.kind
        z0 = check_real("z0", z0, ">= 0 m")
        if not (math.isfinite(z0) and z0 >= 0.0):
            raise ValueError(f"z0 must be a finite height >= 0 m, got {z0!r}")
        self.z0 = z0 / (cone.R * math.sin(cone.beta))
        self.mu = math.inf
        self.G = 0.0
        self.t_contact, self.v_contact = self.z0, 1.0
        self.gs = 0.0
        self.pieces = None
        self.scales = (cone.T_sc, cone.V)

    @property
    def varies(self) -> bool:
        return self.kind != "constant"

    @property
    def is_input(self) -> bool:
        """The speed comes one interval at a time (InputSpeed), not known in advance."""
        return isinstance(self.motion, InputSpeed)

    @property
    def horizon(self) -> float:
        """The last time the motion is known to (an input's last interval, the last sample),
        else oo."""
        return self.pieces.end if self.pieces is not None and self.pieces.extrapolate \
            else math.inf

    def get_state(self) -> dict:
        """What changes as the run goes: an input speed's intervals and its contact."""
        if not self.is_input:
            return {}
        p = self.pieces
        return {"breaks": p.break_array.copy(), "coef": p.coef.copy(),
                "last_input": self.last_input,
                "t_contact": self.t_contact, "v_contact": self.v_contact, "gs": self.gs}

    def checked_state(self, state) -> dict:
        """`state` (plain data from a file, see Solver.set_state_data) checked to be one that
        get_state gives for this motion: {} unless the speed is an input; for an input, the
        breaks (an array of finite times increasing from 0: checked as a whole, where a list
        checked element by element made a restore grow with the run), the (pieces, 4)
        coefficients, the last input (t, v) or None, the contact t_contact, v_contact (each
        None or finite, v_contact only with t_contact) and the frame's acceleration there,
        gs (finite).
        TypeError or ValueError naming the field otherwise."""
        if not self.is_input:
            statedata.fields("motion state", state, ())
            return {}
        d = statedata.fields("motion state", state, ("breaks", "coef", "last_input",
                                                     "t_contact", "v_contact", "gs"))
        breaks = statedata.array("motion state breaks", d["breaks"], (None,))
        if not (len(breaks) and breaks[0] == 0.0):
            raise ValueError("motion state: breaks must be times starting at 0")
        if not (np.diff(breaks) > 0).all():
            raise ValueError("motion state: breaks must increase strictly")
        coef = statedata.array("motion state coef", d["coef"], (len(breaks) - 1, 4))
        last = d["last_input"]
        if last is not None:
            if not (isinstance(last, (tuple, list)) and len(last) == 2):
                raise ValueError("motion state: last_input must be (t, v) or None")
            last = tuple(statedata.real("motion state last_input", x) for x in last)
        if len(coef) and last is None:
            raise ValueError("motion state: input intervals without a last input")
        t_c = statedata.optional_real("motion state t_contact", d["t_contact"], 0.0)
        v_c = statedata.optional_real("motion state v_contact", d["v_contact"])
        if v_c is not None and t_c is None:
            raise ValueError("motion state: a contact speed without a contact time")
        gs = statedata.real("motion state gs", d["gs"])
        return {"breaks": breaks, "coef": coef, "last_input": last, "t_contact": t_c,
                "v_contact": v_c, "gs": gs}

    def set_state(self, state: dict) -> None:
        if not state:
            return
        self.pieces.assign(state["breaks"], state["coef"])
        self.last_input = state["last_input"]
        self.t_contact, self.v_contact = state["t_contact"], state["v_contact"]
        self.gs = state["gs"]

    def extend(self, t0: float, t1: float, V: float, V_end: float | None = None) -> None:
        """An input's next interval [t0, t1] [s] with the speed V [m/s] at t0 (InputSpeed);
        V_end [m/s], if given, is the speed at t1 (linear in between: an iterated coupling's
        guess of the body's speed at the end of the step) in place of the slope of the last
        two values."""
        T, V0 = self.scales
        V = self._finite_input(V, t0)
        a, b, v = t0 / T, t1 / T, V / V0
        p = self.pieces
        if abs(a - p.end) > 1e-9 * max(1.0, abs(a)):
            raise MotionError(f"the input interval starts at t = {t0!r} s, the last one "
                              f"ended at {p.end * T!r} s")
        if V_end is not None:
            slope = (self._finite_input(V_end, t1) / V0 - v) / (b - a)
        else:
            slope = 0.0 if self.last_input is None else \
                (v - self.last_input[1]) / (a - self.last_input[0])
        self.last_input = (a, v)
        p.append(b, [v, slope, 0.0, 0.0])
        if self.t_contact is None:
            self._input_contact()
        elif self.v_contact is None:
            self._contact_at(self.t_contact)

    @staticmethod
    def _finite_input(V, t) -> float:
        V = check_real("V_in", V, "(a speed in m/s)")
        if not math.isfinite(V):
            raise MotionError(f"the input speed V_in = {V!r} m/s at t = {t!r} s is not finite")
        return V

    def _input_contact(self):
        """First contact within the intervals given so far (Z(t) = z0), if any."""
        p = self.pieces
        if float(p.values(p.end)[3]) < self.z0:
            return
        self.t_contact = depth_root(lambda t: float(p.values(t)[3]), self.z0, p.breaks[0], p.end)
        self._contact_at(self.t_contact)

    def locate_contact(self):
        """t where the prescribed depth reaches z0 (Z(t) = z0, Z increasing while v > 0)."""
        p = self.pieces
        if self.z0 == 0.0:
            self.t_contact = 0.0
        else:
            t = 0.0
            step = max(self.z0, 1e-3)
            last = min(self.horizon, 1e6)
            while self.speed(t + step)[3] < self.z0:
                t += step
                if t > last:
                    raise MotionError(
                        "the prescribed motion does not reach the water surface (z0) "
                        + (f"before its last sample, t = {last * self.scales[0]!r} s"
                           if last < 1e6 else "in 1e6 T_sc"))
            hi = self.t_contact = depth_root(lambda t: p.values(t)[3], self.z0, t, t + step)
            if hi > self.horizon:
                raise MotionError(f"the prescribed motion does not reach the water surface "
                                  f"(z0) before its last sample, t = "
                                  f"{self.horizon * self.scales[0]!r} s")
        self._contact_at(self.t_contact)

    def _contact_at(self, t: float) -> None:
        """The speed and the acceleration at contact, from the prescribed speed."""
        v, vdot, _, _ = self.speed(t)
        self.v_contact, self.gs = float(np.ravel(v)[0]), float(np.ravel(vdot)[0])

    def speed(self, t):
        """v, v', v'', Z(t) at the times t for a prescribed speed."""
        return self.pieces.values(t)
