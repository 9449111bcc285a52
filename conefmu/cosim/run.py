"""Running the coupled drop (ConeFMU with motion = input + DropBody) in two masters:

* libcosim (libcosimpy): `run_libcosim(cone_params, body_params, step, t_end, scheme,
  algorithm)`, the system built through the API ("fixed": a fixed-step Jacobi exchange;
  "ecco": libcosim's energy-conservation-based co-simulation with the power bond cone.F /
  cone.V_in - body.V / body.F), or `run_osp_config(path, t_end)` from an
  OspSystemStructure.xml (examples/drop_test);
* FMPy's SSP support: `run_fmpy_ssp(cone_params, body_params, step, t_end, scheme)` writes
  an .ssp and runs `fmpy.ssp.simulation.simulate_ssp` (a fixed-step Jacobi loop);
* an iterating master over fmpy (`run_fmpy_iterated`): each step repeated from the FMUs'
  saved states (fmi2GetFMUstate / fmi2SetFMUstate) until body and cone agree on the speed
  at its end, model.analysis.coupling.iterated_step on the two FMUs (docs/coupling.md §5):
  the cure of the added-mass instability, which libcosim's and FMPy's fixed-step
  algorithms cannot run (they never repeat a step).

Each returns a `CoupledRun`: time histories at the communication points after t = 0 (the
body's V, z, acc; the cone's F, m_added, F_rest, Pdot_e, a and the gauge strains), numpy
arrays, and a status ("ok", or why the run stopped early: a discarded step, e.g. a contact
line that would recede when the exchange diverges). `isolated=True` runs libcosim in a child
process: libcosim ends its process (std::terminate) when an FMU fails to initialise;
`run_libcosim_many(jobs)` runs several in one child.

Both masters exchange once per step, Jacobi-style; they differ at the start: libcosim passes
the outputs of initialisation into the inputs before the first step (cone.V_in = body V0),
FMPy's loop sets every input connector to 0.0 for the first step. The cone then holds
V_in = 0 over the first step; its parameter start_at_V = 1 (set by drop_parameters) makes
it take its parameter V for that step instead, and both masters start the same way: the
body's inputs are 0 in both (the cone starts above the water, where its force is 0).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import system

__all__ = ["CoupledRun", "free_drop_errors", "run_libcosim", "run_libcosim_many", "run_osp_config",
           "run_fmpy_ssp", "run_ssp_file", "run_fmpy_iterated", "build_fmus", "STRAINS"]

STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
_CONE_OUT = ("F", "m_added", "F_rest", "Pdot_e", "a")


@dataclass
class CoupledRun:
    """Time histories of a coupled drop at the communication points t [s] after the start:
    the body's V [m/s] (down), z [m] (vertex depth), acc [m/s2]; the cone's F [N] (up),
    m_added [kg], F_rest [N], Pdot_e [N], a [m] and strains {name: (len(t), 4)} at its four
    gauges (tension positive). status "ok" or the reason the run stopped before t_end."""

    t: np.ndarray
    V: np.ndarray
    z: np.ndarray
    acc: np.ndarray
    F: np.ndarray
    m_added: np.ndarray
    F_rest: np.ndarray
    Pdot_e: np.ndarray
    a: np.ndarray
    strains: dict = field(default_factory=dict)
    status: str = "ok"
    master: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_arrays(self) -> dict:
        out = {k: getattr(self, k) for k in ("t", "V", "z", "acc") + _CONE_OUT}
        out.update({f"eps_{k}": v for k, v in self.strains.items()})
        return out

    @classmethod
    def from_rows(cls, t, body_rows, cone_rows, status, master):
        """From rows of (V, z, acc) and rows of the cone's recorded outputs (CONE_NAMES)."""
        body = np.asarray(body_rows, dtype=float).reshape(-1, 3)
        cone = np.asarray(cone_rows, dtype=float).reshape(-1, len(CONE_NAMES))
        col = {n: cone[:, i] for i, n in enumerate(CONE_NAMES)}
        strains = {s: np.stack([col[f"gauge{k}.eps_{s}"] for k in range(1, 5)], axis=-1)
                   for s in STRAINS}
        return cls(np.asarray(t, dtype=float), body[:, 0], body[:, 1], body[:, 2],
                   *(col[n] for n in _CONE_OUT), strains=strains, status=status,
                   master=master)


CONE_NAMES = _CONE_OUT + tuple(f"gauge{k}.eps_{s}" for k in range(1, 5) for s in STRAINS)
BODY_NAMES = ("V", "z", "acc")


def free_drop_errors(run: CoupledRun, cone, mass: float, z0: float, n_modes: int = 12,
                     window: float = 2e-5) -> dict:
    """The largest errors of a coupled run against the monolithic model.FreeDrop of `cone`
    (body `mass` [kg], vertex `z0` [m] above the water, `n_modes`), each relative to the
    signal's largest value: V, z, and F away from t* (|t - t*| > window [s]): the force drops
    by half at full wetting, and a sample that falls between the two runs' t* (which differ
    by the coupling error) would measure the drop, not the error (0.28 at a sample 5 ns
    before t*, step 5 us, measured)."""
    import model
    ref = model.simulate(cone, n_modes, t_eval=np.r_[0.0, run.t], motion=model.FreeDrop(mass),
                         z0=z0)
    far = np.abs(run.t - ref.t_star) > window
    err = {k: float(np.abs(getattr(run, k) - getattr(ref, k)[1:]).max()
                    / np.abs(getattr(ref, k)).max()) for k in ("V", "z")}
    err["F"] = float(np.abs(run.F - ref.F[1:])[far].max() / np.abs(ref.F).max())
    return err


def build_fmus(dest, n_max: int = 12) -> tuple[Path, Path]:
    """Build ConeFMU.fmu (N_max = n_max) and DropBody.fmu into dest (conefmu.build)."""
    from conefmu.build import build, build_body
    return build(dest, n_max=n_max), build_body(dest)


def _fmus(fmus):
    if fmus is None:
        here = Path("dist")
        fmus = (here / system.CONE_FMU, here / system.BODY_FMU)
    cone, body = (Path(p) for p in fmus)
    for p in (cone, body):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such FMU (build it: python build_fmu.py, or "
                                    "conefmu.cosim.build_fmus(dest))")
    return cone, body


def _check(step, t_end):
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be > 0 s, got {step!r}")
    if not (np.isfinite(t_end) and t_end >= step):
        raise ValueError(f"t_end must be >= step, got {t_end!r}")


def _steps(step, t_end) -> int:
    return int(round(t_end / step))


# ------------------------------------------------------------------------------ libcosim
def run_libcosim(cone_params: dict, body_params: dict, step: float, t_end: float,
                 scheme: str = "plain", algorithm: str = "fixed", fmus=None,
                 ecco: dict | None = None, isolated: bool = False) -> CoupledRun:
    """The coupled drop in libcosim, built through libcosimpy's API.

    cone_params / body_params: the FMUs' parameters by name (drop_parameters gives them;
    the body's `corrected` is set from scheme here). step [s] is rounded to whole
    nanoseconds (libcosim's clock); algorithm "fixed" steps it t_end / step times, "ecco"
    starts with it and lets libcosim's ECCO controller change it (ecco: changes to
    system.ecco_parameters). fmus: (ConeFMU.fmu, DropBody.fmu), default dist/."""
    args = _api_args(cone_params, body_params, step, t_end, scheme, algorithm, fmus, ecco)
    if isolated:
        return _in_child([("api", args)])[0]
    return _libcosim_api(**args)


def _api_args(cone_params, body_params, step, t_end, scheme="plain", algorithm="fixed",
              fmus=None, ecco=None) -> dict:
    _check(step, t_end)
    system.check_scheme(scheme)
    if algorithm not in system.ALGORITHMS:
        raise ValueError(f"algorithm must be one of {', '.join(system.ALGORITHMS)}, got "
                         f"{algorithm!r}")
    cone_fmu, body_fmu = _fmus(fmus)
    return {"cone_fmu": str(cone_fmu), "body_fmu": str(body_fmu), "cone": dict(cone_params),
            "body": dict(body_params, corrected=scheme != "plain"), "step": step,
            "t_end": t_end, "scheme": scheme, "algorithm": algorithm, "ecco": ecco}


def run_libcosim_many(jobs, isolated: bool = True) -> list:
    """Several libcosim runs, in ONE child process by default (a process start and the
    FMUs' first load paid once): each job is a dict of run_libcosim's arguments (cone_params,
    body_params, step, t_end and optionally scheme, algorithm, fmus, ecco), or {"osp": path
    of an OspSystemStructure.xml, "t_end": ...}. Returns their CoupledRuns in order. If an FMU
    fails to initialise, libcosim ends the child: RuntimeError for the whole batch."""
    prepared = []
    for job in jobs:
        job = dict(job)
        if "osp" in job:
            prepared.append(("osp", {"path": str(Path(job["osp"]).resolve()),
                                     "t_end": job["t_end"]}))
        else:
            prepared.append(("api", _api_args(**job)))
    if isolated:
        return _in_child(prepared)
    return [_libcosim_api(**a) if k == "api" else _libcosim_osp(**a) for k, a in prepared]


def run_osp_config(path, t_end: float, isolated: bool = False) -> CoupledRun:
    """An OspSystemStructure.xml of the coupled drop (system.osp_system_structure;
    examples/drop_test), loaded with CosimExecution.from_osp_config_file and run to t_end.
    The FMUs must be where its sources point (relative to the file)."""
    args = {"path": str(Path(path).resolve()), "t_end": t_end}
    if isolated:
        return _in_child([("osp", args)])[0]
    return _libcosim_osp(**args)


def _libcosim_quiet():
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)


def _set_initial(execution, index, variables, params):
    from libcosimpy.CosimEnums import CosimVariableType
    for name, value in params.items():
        var = variables.get(name)
        if var is None:
            raise ValueError(f"{name!r} is not a variable of slave {index}")
        kind = CosimVariableType(var.type)
        if kind is CosimVariableType.REAL:
            ok = execution.real_initial_value(index, var.reference, float(value))
        elif kind is CosimVariableType.INTEGER:
            ok = execution.integer_initial_value(index, var.reference, int(value))
        elif kind is CosimVariableType.BOOLEAN:
            ok = execution.boolean_initial_value(index, var.reference, bool(value))
        else:
            ok = execution.string_initial_value(index, var.reference, str(value))
        if not ok:
            raise RuntimeError(f"libcosim refused the initial value {name} = {value!r}")


def _variables(execution, index) -> dict:
    return {v.name.decode(): v for v in execution.slave_variables(index)}


def _libcosim_api(cone_fmu, body_fmu, cone, body, step, t_end, scheme, algorithm, ecco):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimSlave import CosimLocalSlave
    _libcosim_quiet()
    step_ns = int(round(step * 1e9))
    if algorithm == "ecco":
        from libcosimpy.CosimAlgorithm import CosimAlgorithm, EccoParams
        p = system.ecco_parameters(step_ns / 1e9, **(ecco or {}))
        algo = CosimAlgorithm.create_ecco_algorithm(EccoParams(**p))
        execution = CosimExecution.from_algorithm(algo)
    else:
        algo = None
        execution = CosimExecution.from_step_size(step_ns)
    ic = execution.add_local_slave(CosimLocalSlave(fmu_path=str(cone_fmu),
                                                   instance_name=system.CONE))
    ib = execution.add_local_slave(CosimLocalSlave(fmu_path=str(body_fmu),
                                                   instance_name=system.BODY))
    vc, vb = _variables(execution, ic), _variables(execution, ib)
    _set_initial(execution, ic, vc, cone)
    _set_initial(execution, ib, vb, body)
    index = {system.CONE: (ic, vc), system.BODY: (ib, vb)}
    for a, out, b, inp in system.connections(scheme):
        (ia, va), (ib_, vb_) = index[a], index[b]
        if execution.connect_real_variables(ia, va[out].reference, ib_, vb_[inp].reference) \
                is False:
            raise RuntimeError(f"libcosim refused the connection {a}.{out} -> {b}.{inp}")
    if algo is not None:
        rc = algo.add_power_bond(ic, vc["F"].reference, vc["V_in"].reference,
                                 ib, vb["V"].reference, vb["F"].reference)
        if rc != 0:
            raise RuntimeError("libcosim refused the power bond cone.F/V_in - body.V/F")
    return _drive(execution, ic, ib, t_end, step_ns, "libcosim-" + algorithm, keep=algo)


def _libcosim_osp(path, t_end):
    from libcosimpy.CosimExecution import CosimExecution
    _libcosim_quiet()
    execution = CosimExecution.from_osp_config_file(path)
    ic = execution.slave_index_from_instance_name(system.CONE)
    ib = execution.slave_index_from_instance_name(system.BODY)
    if ic is None or ib is None:
        raise ValueError(f"{path}: the system needs simulators named {system.CONE!r} and "
                         f"{system.BODY!r}")
    text = Path(path).read_text()
    step = float(text.split("<BaseStepSize>")[1].split("</BaseStepSize>")[0])
    ecco = "<Algorithm>ecco</Algorithm>" in text
    return _drive(execution, ic, ib, t_end, int(round(step * 1e9)),
                  "libcosim-osp-ecco" if ecco else "libcosim-osp")


def _drive(execution, ic, ib, t_end, step_ns, master, keep=None):
    """Step the execution one step at a time to t_end (ns), reading the outputs after each
    step; stop at the first step that fails (a slave discarded it)."""
    from libcosimpy.CosimObserver import CosimObserver
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    vc, vb = _variables(execution, ic), _variables(execution, ib)
    cone_refs = [vc[n].reference for n in CONE_NAMES]
    body_refs = [vb[n].reference for n in BODY_NAMES]
    end_ns = int(round(t_end * 1e9))
    t, body_rows, cone_rows, status = [], [], [], "ok"
    now = 0
    # a fixed step ends on the step nearest t_end; ECCO's steps vary: it runs past t_end
    limit = end_ns if master.endswith("ecco") else end_ns - step_ns // 2
    while now < limit:
        if not execution.step(1):
            status = f"stopped at t = {now / 1e9!r} s: a step failed (a slave discarded it)"
            break
        now = int(execution.status().current_time)
        t.append(now / 1e9)
        body_rows.append(list(observer.last_real_values(ib, body_refs)))
        cone_rows.append(list(observer.last_real_values(ic, cone_refs)))
    del keep
    return CoupledRun.from_rows(t, body_rows, cone_rows, status, master)


# ------------------------------------------------------------------------------ isolation
def _in_child(jobs) -> list:
    """Run [(kind, args), ...] in a child process (python -m conefmu.cosim.run)."""
    with tempfile.TemporaryDirectory(prefix="conefmu_cosim_") as tmp:
        out = Path(tmp) / "runs.npz"
        proc = subprocess.run([sys.executable, "-m", "conefmu.cosim.run", json.dumps(jobs),
                               str(out)], capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"the libcosim child process failed (exit code "
                               f"{proc.returncode}): {proc.stderr[-2000:]}"
                               f"{proc.stdout[-2000:]}")
        with np.load(out, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    runs = []
    for i in range(len(jobs)):
        d = {k.split(":", 1)[1]: v for k, v in data.items() if k.startswith(f"{i}:")}
        meta = json.loads(str(d.pop("meta")))
        strains = {s: d.pop(f"eps_{s}") for s in STRAINS}
        runs.append(CoupledRun(**d, strains=strains, **meta))
    return runs


def _child_main(argv) -> int:
    jobs, out = json.loads(argv[0]), argv[1]
    arrays = {}
    for i, (kind, args) in enumerate(jobs):
        run = _libcosim_api(**args) if kind == "api" else _libcosim_osp(**args)
        arrays[f"{i}:meta"] = np.array(json.dumps({"status": run.status,
                                                   "master": run.master}))
        arrays.update({f"{i}:{k}": v for k, v in run.to_arrays().items()})
    np.savez(out, **arrays)
    return 0


# ------------------------------------------------------------------------------ FMPy SSP
@contextlib.contextmanager
def _fmpy_values_by_type():
    """fmpy 0.3's SSP loop sets parameters with float()/int()/`value != 0.0` and refuses
    String variables ("Unsupported type"): a Boolean given as "false" in an .ssd would be
    set true, and ConeFMU's `motion` cannot be set at all. Within this block its set_value
    also sets Strings (fmi2SetString) and reads Boolean literals; everything else is
    fmpy's own code."""
    from fmpy.ssp import simulation as sim
    original = sim.set_value

    def set_value(component, name, value):
        variable = component.variables[name]
        if variable.type == "String":
            component.fmu.setString([variable.valueReference], [str(value)])
        elif variable.type == "Boolean" and isinstance(value, str):
            if value not in ("true", "false", "1", "0"):
                raise ValueError(f"{component.name}.{name}: {value!r} is not a Boolean")
            component.fmu.setBoolean([variable.valueReference], [value in ("true", "1")])
        else:
            original(component, name, value)

    sim.set_value = set_value
    try:
        yield sim
    finally:
        sim.set_value = original


def parameter_set_of(ssp_path):
    """The parameter values bound to each component in an .ssp's SystemStructure.ssd, as
    one fmpy ParameterSet with names "<component>.<variable>" (fmpy's simulate_ssp applies
    a parameter set it is given, not the .ssd's bindings)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd
    ssd = read_ssd(str(ssp_path))
    params = []
    for comp in find_components(ssd.system):
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    params.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type,
                                            value=p.value))
    return ParameterSet(name="bindings", parameters=params)


def run_ssp_file(ssp_path, step: float, t_end: float) -> CoupledRun:
    """An .ssp of the coupled drop (system.ssd + write_ssp) run by FMPy's SSP loop."""
    _check(step, t_end)
    with _fmpy_values_by_type() as sim:
        result = sim.simulate_ssp(str(ssp_path), stop_time=t_end - 0.5 * step,
                                  step_size=step, parameter_set=parameter_set_of(ssp_path))
    # fmpy labels each row with the step's start time; the values are those after the step
    n = len(result)
    t = (np.arange(n) + 1) * step
    body = np.stack([result[f"body.{k}"] for k in BODY_NAMES], axis=-1)
    cone = np.stack([result[f"cone.{k}"] for k in CONE_NAMES], axis=-1)
    return CoupledRun.from_rows(t, body, cone, "ok", "fmpy-ssp")


def run_fmpy_ssp(cone_params: dict, body_params: dict, step: float, t_end: float,
                 scheme: str = "plain", fmus=None) -> CoupledRun:
    """The coupled drop in FMPy's SSP support: writes the .ssp of the scheme (system.ssd,
    the FMUs inside) in a temporary folder and runs it with fixed steps `step` [s] to t_end.
    A discarded step raises (fmpy's loop does not stop on it)."""
    _check(step, t_end)
    system.check_scheme(scheme)
    cone_fmu, body_fmu = _fmus(fmus)
    body_params = dict(body_params, corrected=scheme != "plain")
    with tempfile.TemporaryDirectory(prefix="conefmu_ssp_") as tmp:
        ssp = system.write_ssp(Path(tmp) / "drop.ssp",
                               system.ssd(cone_params, body_params, step, t_end, scheme),
                               cone_fmu, body_fmu)
        return run_ssp_file(ssp, step, t_end)


# ------------------------------------------------------------------ the iterating master
class _FmpySlave:
    """One FMU in fmpy (FMU2Slave), instantiated and initialised with `params` (names ->
    values, set by their declared type); get_state / set_state are fmi2GetFMUstate /
    fmi2SetFMUstate, keeping one saved state at a time (the last is freed when the next is
    taken: a step needs only its start)."""

    def __init__(self, path, params: dict, name: str):
        import fmpy
        from fmpy.fmi2 import FMU2Slave
        md = fmpy.read_model_description(str(path))
        self._dir = fmpy.extract(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        types = {v.name: v.type for v in md.modelVariables}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._dir,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(loggingOn=False)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        setters = {"Real": (self.fmu.setReal, float), "Integer": (self.fmu.setInteger, int),
                   "Boolean": (self.fmu.setBoolean, bool), "String": (self.fmu.setString, str)}
        for key, value in params.items():
            setter, cast = setters[types[key]]
            setter([self.vr[key]], [cast(value)])
        self.fmu.exitInitializationMode()
        self._saved = None

    def real(self, *names) -> list:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set_real(self, **values) -> None:
        self.fmu.setReal([self.vr[n] for n in values], [float(v) for v in values.values()])

    def save(self):
        if self._saved is not None:
            self.fmu.freeFMUstate(self._saved)
        self._saved = self.fmu.getFMUstate()
        return self._saved

    def close(self) -> None:
        import shutil
        if self._saved is not None:
            self.fmu.freeFMUstate(self._saved)
            self._saved = None
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)


class StepDiscarded(ArithmeticError):
    """ConeFMU discarded a step (fmi2Discard: a Wagner breakdown, the cause in its log), an
    error iterated_step treats as the cone's breakdown on a trial speed."""


class FmuCone:
    """ConeFMU (motion = input, input_end = 1) as iterated_step's cone side: step(t0, t1,
    V_in, V_end) sets V_in, V_in_end and steps (StepDiscarded if the FMU discards it);
    `out` holds its outputs after the step."""

    OUT = ("F", "P_fe") + CONE_NAMES[1:]

    def __init__(self, slave: _FmpySlave):
        self.slave = slave
        self.out = dict(zip(self.OUT, slave.real(*self.OUT), strict=True))

    def get_state(self):
        return self.slave.save(), dict(self.out)

    def set_state(self, state) -> None:
        self.slave.fmu.setFMUstate(state[0])
        self.out = dict(state[1])

    def step(self, t0: float, t1: float, V_in: float, V_end: float) -> dict:
        from fmpy.fmi1 import FMICallException
        self.slave.set_real(V_in=V_in, V_in_end=V_end)
        try:
            self.slave.fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
        except FMICallException as exc:
            if exc.status != 2:                                 # fmi2Discard
                raise
            raise StepDiscarded(f"ConeFMU discarded the step [{t0:.6g}, {t1:.6g}] s with "
                                f"V_in = {V_in:.6g}, V_in_end = {V_end:.6g} m/s") from None
        self.out = dict(zip(self.OUT, self.slave.real(*self.OUT), strict=True))
        return self.out


class FmuBody:
    """DropBody (plain, held inputs) as iterated_step's body: step(t0, h, F) sets F and
    steps; V, z, acc after the step."""

    def __init__(self, slave: _FmpySlave):
        self.slave = slave
        self.V, self.z, self.acc = slave.real("V", "z", "acc")

    def get_state(self):
        return self.slave.save(), (self.V, self.z, self.acc)

    def set_state(self, state) -> None:
        self.slave.fmu.setFMUstate(state[0])
        self.V, self.z, self.acc = state[1]

    def step(self, t0: float, h: float, F: float) -> None:
        self.slave.set_real(F=F)
        self.slave.fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=h)
        self.V, self.z, self.acc = self.slave.real("V", "z", "acc")


def run_fmpy_iterated(cone_params: dict, body_params: dict, step: float, t_end: float,
                      tol: float | None = None, fmus=None) -> tuple[CoupledRun, np.ndarray]:
    """The coupled drop with the iterated exchange over the two FMUs in fmpy (see the module
    docstring): cone_params, body_params as drop_parameters gives them (the cone gets
    input_end = 1 and start_at_V = 0 here, the body the plain, held exchange), fixed steps
    `step` [s] to t_end, residual tolerance tol relative to V0 (coupling.ITERATION_TOL by
    default). Returns the run and the cone steps taken per communication step. A step that
    does not converge, a discarded step or a Wagner breakdown ends the run early with the
    reason as its status."""
    from fmpy.fmi1 import FMICallException

    from model.analysis import coupling
    _check(step, t_end)
    cone_fmu, body_fmu = _fmus(fmus)
    tol = coupling.ITERATION_TOL if tol is None else tol
    cp = dict(cone_params, input_end=1, start_at_V=0, V_in_end=cone_params["V"])
    bp = dict(body_params, corrected=0, extrapolate=0)
    n = _steps(step, t_end)
    cone = FmuCone(_FmpySlave(cone_fmu, cp, "cone"))
    body = FmuBody(_FmpySlave(body_fmu, bp, "body"))
    rows_b, rows_c, iters, status = [], [], [], "ok"
    exchange = coupling.IteratedExchange(cone, body, float(bp["g"]), tol * abs(float(cp["V"])))
    try:
        for k in range(n):
            t0, t1 = k * step, (k + 1) * step
            try:
                m = exchange.step(t0, t1)
            except (ArithmeticError, FMICallException) as exc:   # CouplingError, a discard
                status = f"{type(exc).__name__} at t = {t1:.6g} s: {exc}"
                break
            iters.append(m)
            rows_b.append((body.V, body.z, body.acc))
            rows_c.append([cone.out[name] for name in CONE_NAMES])
    finally:
        cone.slave.close()
        body.slave.close()
    t = (np.arange(len(rows_b)) + 1) * step
    return (CoupledRun.from_rows(t, rows_b, rows_c, status, "fmpy-iterated"),
            np.asarray(iters, dtype=int))


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
