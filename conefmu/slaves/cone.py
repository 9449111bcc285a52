"""ConeFMU: the FMI 2.0 co-simulation slave, a thin adapter over `model.Solver`.

No physics here: parameters become a `model.Cone`, `do_step(t, h)` advances the solver to
t + h (time since the start of the experiment), outputs are read off its snapshot. The FMU
therefore gives exactly the library's numbers; the communication step never changes them.
`build_fmu.py` subclasses `ConeFMUBase` with the number of b[n] outputs fixed (`n_max`).

Motion (parameter `motion`): "constant" (the paper: speed V), "free_drop" (a body of `mass`
under gravity `g`, speed V at t = 0) or "input": the speed is the input V_in, read at the
start of each communication step and continued linearly over it with the slope of the last
two values read (held over the first step); see model.dynamics.motion.InputSpeed.
At initialisation one log line beginning `kernel:` says which code runs radau13: the library
the FMU ships ("shipped"), one built on this host ("compiled") or its numpy code ("numpy").
"""

from __future__ import annotations

import math

import numpy as np

from conefmu.fmi import DefaultExperiment, FmiSlave, SlaveError, StepDiscard

import model
from model.analysis import fidelity
from model.dynamics.motion import InputSpeed, MotionError
from model.integrate import DEFAULT_RTOL, kernel
from model.solver import W_MAX_POINTS

MOTIONS = ("constant", "input", "free_drop")

GAUGE_DEFAULTS = (0.25, 0.5, 0.75, 0.95)
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
_CONE = model.Cone()        # defaults: the paper's case 2 at V = 12 m/s


class ConeFMUBase(FmiSlave):
    """Elastic conical shell entering water (Wagner theory, normal modes): at constant speed,
    in a free drop or at the speed of an input."""

    n_max = 20
    author = "conefmu"
    description = ("Hydroelastic slamming of an elastic conical shell (Wagner theory, "
                   "normal-mode method): wetted radius, modal amplitudes, force, strains")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.04, step_size=1e-4)
    discard_exceptions = (StepDiscard, ArithmeticError, MotionError)
    # _publish checks its arrays at once; the generic check calls all 45 getters per step.
    check_finite_outputs = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        c = _CONE
        self.h, self.beta, self.V, self.R = c.h, c.beta, c.V, c.R
        self.E, self.rho_s, self.nu, self.rho = c.E, c.rho_s, c.nu, c.rho
        self.N = min(20, self.n_max)
        self.rtol = DEFAULT_RTOL
        self.fidelity = "shell"
        self.tolerance = 0.05
        self._gauges = list(GAUGE_DEFAULTS)
        par = self.parameter
        par("h", unit="m", min=1e-6, max=1.0, description="shell thickness (h < R)")
        par("beta", unit="rad", display_unit="deg", min=1e-6, max=math.radians(30),
            description="deadrise angle of the cone, 0 < beta <= 30 deg")
        par("V", unit="m/s", min=1e-6, max=1e3, description="constant entry speed")
        par("N", vtype=int, min=1, max=self.n_max, description="number of plate modes")
        par("R", unit="m", min=1e-6, max=1e3, description="length of the cone generator")
        par("E", unit="Pa", min=1e3, max=1e15, description="Young's modulus of the shell")
        par("rho_s", unit="kg/m3", min=1.0, max=1e5, description="density of the shell")
        par("nu", unit="1", min=1e-6, max=0.499999, description="Poisson ratio, 0 < nu < 0.5")
        par("rho", unit="kg/m3", min=1.0, max=1e5, description="density of the liquid")
        par("rtol", unit="1", min=1e-12, max=1e-3,
            description="relative tolerance of the time integration (Radau IIA of order "
                        "13; an rtol above 1e-5 runs at 1e-5); with fidelity = auto the plan "
                        "sets it")
        par("fidelity", vtype=str,
            description="model: shell (the paper's cone), plate (Scolan, delta = 0), "
                        "quasistatic (rigid-cone load on the static shell), rigid (closed "
                        "form), or auto (the cheapest that meets 'tolerance', model.plan)")
        par("tolerance", unit="1", min=1e-6, max=0.999,
            description="relative error allowed on force, deflection and strain histories "
                        "when fidelity = auto")
        for k in range(4):
            par(f"gauge{k + 1}.x_rel", unit="1", min=1e-6, max=1.0,
                description=f"strain gauge {k + 1}: position along the generator, x/R in (0, 1]",
                getter=lambda k=k: self._gauges[k],
                setter=lambda v, k=k: self._gauges.__setitem__(k, float(v)))
        self._out = {"a": 0.0, "adot": 0.0, "F": 0.0, "w_max": 0.0}
        self._stage = 1
        self._b = np.zeros(self.n_max)
        self._gauge_out = np.zeros((4, 1 + len(STRAINS)))
        out = self.output
        out("a", unit="m", description="wetted radius of the cone (R once fully wetted)",
            getter=lambda: self._out["a"])
        out("adot", unit="m/s", description="speed of the contact line",
            getter=lambda: self._out["adot"])
        out("stage", vtype=int, description="1: impact stage (a < R), 2: penetration stage",
            getter=lambda: self._stage)
        out("F", unit="N", description="hydrodynamic force on the cone (upward)",
            getter=lambda: self._out["F"])
        out("w_max", unit="m", description="largest |normal deflection| over the shell now",
            getter=lambda: self._out["w_max"])
        for n in range(self.n_max):
            out(f"b[{n + 1}]", unit="m",
                description=f"amplitude of plate mode {n + 1} (0 if {n + 1} > N)",
                getter=lambda n=n: float(self._b[n]))
        for k in range(4):
            out(f"gauge{k + 1}.w", unit="m", description=f"normal deflection at gauge {k + 1}",
                getter=lambda k=k: float(self._gauge_out[k, 0]))
            for j, name in enumerate(STRAINS):
                surface = "inner (dry, upper)" if "inner" in name else "outer (wetted)"
                direction = "along the generator" if name.startswith("xx") else "azimuthal"
                out(f"gauge{k + 1}.eps_{name}", unit="1",
                    description=f"strain {direction} on the {surface} surface at gauge "
                                f"{k + 1}, tension positive",
                    getter=lambda k=k, j=j: float(self._gauge_out[k, 1 + j]))
        # the motion (issue 13), declared last so that the variables above keep their
        # value references
        self.motion, self.mass, self.g, self.z0, self.V_in = "constant", 1000.0, 9.81, 0.0, c.V
        par("motion", vtype=str,
            description="motion of the cone: constant (speed V, the paper), free_drop (a body "
                        "of mass 'mass' under gravity 'g', speed V at t = 0) or input (the "
                        "speed is the input V_in; V only sets the scales)")
        par("mass", unit="kg", min=1e-6, max=1e12,
            description="mass of the whole body, frame and shell, for motion = free_drop "
                        "(more than the shell's own mass rho_s h pi R^2)")
        par("g", unit="m/s2", min=0.0, max=1e3,
            description="gravity on the body for motion = free_drop")
        par("z0", unit="m", min=0.0, max=1e3,
            description="initial height of the vertex above the water surface")
        self.input("V_in", unit="m/s", min=-1e3, max=1e3,
                   description="speed of the body, downward positive, for motion = input: read "
                               "at the start of each communication step and continued over "
                               "it linearly with the slope of the last two values read (held "
                               "over the first step)")
        self._body = {"V_body": c.V, "z": 0.0, "acc": 0.0, "m_added": 0.0}
        out("V_body", unit="m/s", description="speed of the body, downward positive",
            getter=lambda: self._body["V_body"])
        out("z", unit="m", description="depth of the vertex below the undisturbed surface "
                                       "(negative before contact)",
            getter=lambda: self._body["z"])
        out("acc", unit="m/s2", description="acceleration of the body dV/dt (negative while "
                                            "the water decelerates it)",
            getter=lambda: self._body["acc"])
        out("m_added", unit="kg", description="added mass of the wetted disc, 4 rho a^3 / 3",
            getter=lambda: self._body["m_added"])
        self._solver = None
        self._t_comm = 0.0

    # -------------------------------------------------------------- hooks
    def on_setup_experiment(self, start_time, stop_time, tolerance):
        self._start_time = float(start_time or 0.0)

    def validate_parameters(self):
        super().validate_parameters()
        try:
            cone = model.Cone(h=self.h, beta=self.beta, V=self.V, R=self.R, E=self.E,
                              rho_s=self.rho_s, nu=self.nu, rho=self.rho)
        except (ValueError, TypeError) as exc:
            raise SlaveError(f"invalid parameter: {exc}") from None
        if not 1 <= int(self.N) <= self.n_max:
            raise SlaveError(f"parameter N = {self.N} must be in 1..{self.n_max} (N_max of "
                             "this FMU; rebuild with build_fmu.py --n-max for more)")
        for k, x in enumerate(self._gauges):
            if not (math.isfinite(x) and 0.0 < x <= 1.0):
                raise SlaveError(f"parameter gauge{k + 1}.x_rel = {x} must be in (0, 1]")
        if self.fidelity not in fidelity.FIDELITIES:
            raise SlaveError(f"parameter fidelity = {self.fidelity!r} must be one of "
                             f"{', '.join(fidelity.FIDELITIES)}")
        if self.motion not in MOTIONS:
            raise SlaveError(f"parameter motion = {self.motion!r} must be one of "
                             f"{', '.join(MOTIONS)}")
        if self.motion == "input" and self.fidelity in ("rigid", "quasistatic"):
            raise SlaveError(f"parameter fidelity = {self.fidelity!r} needs the whole motion in "
                             "advance; with motion = input use shell, plate or auto")
        try:
            if self.motion == "free_drop":
                self._motion = model.FreeDrop(self.mass, g=self.g)
                self._motion.bind(cone, self.z0)          # checks mass against the shell
            elif self.motion == "input":
                self._motion = InputSpeed()
            else:
                self._motion = model.ConstantSpeed()
        except (ValueError, TypeError) as exc:
            raise SlaveError(f"invalid parameter: {exc}") from None
        self._cone = cone

    def on_exit_initialization(self):
        # The same choice as simulate(..., fidelity=...): one code path for FMU and library.
        options = {} if self.fidelity == "auto" else {"rtol": self.rtol}
        models = ("plate", "shell") if self.motion == "input" else fidelity.MODEL_ORDER
        kind, n_modes, options, plan = fidelity.resolve(
            self._cone, self.fidelity, self.tolerance, "shell", int(self.N), options,
            models=models)
        if plan is not None:
            self.log(f"fidelity auto: {plan.reason}")
        self._solver = model.Solver(self._cone, n_modes=n_modes, model=kind, motion=self._motion,
                                    z0=self.z0, **options)
        if self._solver.stepper is None:
            self.log(f"kernel: not used ({kind} is a closed form)")
        else:
            self.log(f"kernel: {kernel.describe()}")
        gauges = np.array(self._gauges)
        self._w_op = self._solver.deflection_operator(np.linspace(0.0, 1.0, W_MAX_POINTS))
        self._gauge_w = self._solver.deflection_operator(gauges)
        ops = self._solver.strain_operators(gauges)
        self._gauge_ops = np.stack([ops[name] for name in STRAINS])     # (4 strains, N, 4)
        self._t_comm = getattr(self, "_start_time", 0.0)
        if self.motion == "input":
            self._publish_body_only(self.V_in)
        else:
            self._publish(self._solver.advance_to(0.0))

    def step(self, current_time, step_size):
        if self._solver is None:
            raise SlaveError("doStep called before the FMU was initialised")
        if not (step_size > 0 and math.isfinite(step_size)):
            raise SlaveError(f"communication step size must be > 0, got {step_size}")
        if abs(current_time - self._t_comm) > 1e-9 * max(1.0, abs(current_time)):
            raise SlaveError(f"doStep starts at t = {current_time} s but the last "
                             f"communication point is t = {self._t_comm} s")
        t_new = current_time + step_size
        t0 = getattr(self, "_start_time", 0.0)
        if self.motion == "input":
            self._solver.motion.extend(current_time - t0, t_new - t0, self.V_in)
        self._publish(self._solver.advance_to(t_new - t0))
        self._t_comm = t_new
        return True

    def _publish_body_only(self, V):
        """Outputs before the first step of an input-driven motion: nothing has moved yet."""
        self._body = {"V_body": float(V), "z": -float(self.z0), "acc": 0.0, "m_added": 0.0}

    def _publish(self, snap):
        N = self._solver.n_modes
        self._out = {"a": float(snap.a), "adot": float(snap.adot), "F": float(snap.F),
                     "w_max": float(np.abs(snap.b @ self._w_op).max())}
        self._stage = int(snap.stage)
        self._b = np.zeros(self.n_max)
        self._b[:N] = snap.b
        self._gauge_out = np.empty((4, 1 + len(STRAINS)))
        self._gauge_out[:, 0] = snap.b @ self._gauge_w
        self._gauge_out[:, 1:] = np.einsum("n,snk->ks", snap.b, self._gauge_ops)
        self._body = {"V_body": float(snap.V), "z": float(snap.z), "acc": float(snap.acc),
                      "m_added": float(snap.m_added)}
        if not (np.all(np.isfinite(self._gauge_out)) and np.all(np.isfinite(self._b))
                and all(math.isfinite(v) for v in self._out.values())
                and all(math.isfinite(v) for v in self._body.values())):
            raise model.SolverError(f"non-finite outputs at t = {snap.t:.6g} s")

    # --------------------------------------------------------------- state
    def get_full_state(self):
        state = super().get_full_state()
        state.update(solver=None if self._solver is None else self._solver.get_state(),
                     out=dict(self._out), stage=self._stage, b=self._b.copy(),
                     gauge_out=self._gauge_out.copy(), t_comm=self._t_comm,
                     body=dict(self._body))
        return state

    def set_full_state(self, state):
        super().set_full_state(state)
        if state.get("solver") is not None and self._solver is not None:
            self._solver.set_state(state["solver"])
        self._out, self._stage = dict(state["out"]), state["stage"]
        self._b, self._gauge_out = state["b"].copy(), state["gauge_out"].copy()
        self._t_comm = state["t_comm"]
        self._body = dict(state["body"])


class ConeFMU(ConeFMUBase):
    """The default build: N_max = 20."""
    n_max = 20
