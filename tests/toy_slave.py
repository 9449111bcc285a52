"""Toy FMU for the conefmu.fmi plumbing tests: a damped oscillator.

    mass * x'' + damping * x' + stiffness * x = force

It exercises what the real ConeFMU slave needs: parameters with units and ranges
(one with displayUnit deg), an Integer parameter, Real/Boolean inputs, a
calculatedParameter, outputs read from a hidden numpy state, a cross-parameter check
that fails initialisation, and a step that can be told to discard.
"""

import numpy as np

from conefmu.fmi import DefaultExperiment, FmiSlave, SlaveError, StepDiscard


class ToyOscillator(FmiSlave):
    description = "Damped oscillator (toy slave for the conefmu.fmi tests)"
    author = "conefmu"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mass = 1.0
        self.stiffness = 100.0
        self.damping = 0.5
        self.x0 = 0.01
        self.phase = 0.0
        self.substeps = 10
        self.force = 0.0
        self.request_discard = False
        self.defer_init_errors = False

        self.parameter("mass", unit="kg", min=1e-6, max=1e6, description="oscillating mass")
        self.parameter("stiffness", unit="N/m", min=0.0, max=1e9, description="spring stiffness")
        self.parameter("damping", unit="N.s/m", min=0.0, max=1e6, description="viscous damping")
        self.parameter("x0", unit="m", min=-1.0, max=1.0, description="initial amplitude")
        self.parameter(
            "phase",
            unit="rad",
            display_unit="deg",
            min=-np.pi,
            max=np.pi,
            description="initial phase: x = x0 cos(phase), v = -x0 omega sin(phase)",
        )
        self.parameter("substeps", vtype=int, min=1, max=1000, description="RK4 substeps per step")
        self.parameter(
            "defer_init_errors",
            vtype=bool,
            description="plumbing switch: init_error_policy 'defer' instead of 'auto' "
            "(fatal, except in libcosim)",
        )
        self.input("force", unit="N", description="external force")
        self.input("request_discard", vtype=bool, description="make the next step discard")
        self.calculated_parameter(
            "omega",
            unit="rad/s",
            description="undamped natural frequency",
            getter=lambda: float(np.sqrt(self.stiffness / self.mass)),
        )
        self.output("x", unit="m", description="displacement", getter=lambda: float(self._y[0]))
        self.output("v", unit="m/s", description="velocity", getter=lambda: float(self._y[1]))
        self.output(
            "dissipated",
            unit="J",
            description="energy dissipated by damping",
            getter=lambda: float(self._dissipated),
        )
        self.output("steps", vtype=int, description="steps taken", getter=lambda: self._steps)

        # Hidden state (not FMI variables): must survive get/set FMU state.
        self._y = np.zeros(2)
        self._dissipated = 0.0
        self._steps = 0

    @property
    def init_error_policy(self):
        return "defer" if self.defer_init_errors else "auto"

    def validate_parameters(self):
        super().validate_parameters()  # declared ranges
        zeta = self.damping / (2.0 * np.sqrt(self.stiffness * self.mass))
        if zeta > 100.0:
            raise SlaveError(
                f"parameters 'damping', 'stiffness', 'mass': damping ratio {zeta:.4g} > 100"
            )

    def on_exit_initialization(self):
        omega = np.sqrt(self.stiffness / self.mass)
        self._y = np.array([self.x0 * np.cos(self.phase), -self.x0 * omega * np.sin(self.phase)])
        self._dissipated = 0.0
        self._steps = 0

    def _rhs(self, y):
        x, v = y
        return np.array([v, (self.force - self.damping * v - self.stiffness * x) / self.mass])

    def step(self, current_time, step_size):
        if self.request_discard:
            raise StepDiscard("requested by input 'request_discard' (100% deliberate)")
        h = step_size / self.substeps
        omega_h = np.sqrt(self.stiffness / self.mass) * h
        if omega_h > 2.5:  # RK4 stability limit is ~2.8: ask the master for a smaller step
            raise StepDiscard(f"omega*h = {omega_h:.3g} > 2.5; use a smaller step or more substeps")
        y = self._y.copy()
        dissipated = self._dissipated
        for _ in range(self.substeps):
            k1 = self._rhs(y)
            k2 = self._rhs(y + 0.5 * h * k1)
            k3 = self._rhs(y + 0.5 * h * k2)
            k4 = self._rhs(y + h * k3)
            y_new = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            dissipated += self.damping * 0.5 * (y[1] ** 2 + y_new[1] ** 2) * h
            y = y_new
        # Commit only a complete step, so a discarded step leaves the state untouched. In
        # place, and set_full_state keeps the array it is given: a slave may, so the
        # plumbing must copy a saved state both ways (tests/test_fmi_plumbing.py).
        self._y[:] = y
        self._dissipated = dissipated
        self._steps += 1

    def get_full_state(self):
        state = super().get_full_state()
        state.update(y=self._y, dissipated=self._dissipated, steps=self._steps)
        return state

    def set_full_state(self, state):
        super().set_full_state(state)
        self._y = np.asarray(state["y"], dtype=float)
        self._dissipated = state["dissipated"]
        self._steps = state["steps"]
