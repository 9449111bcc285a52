"""The coupled drop test (issue 17): ConeFMU (motion = input) and DropBody exchanging force
and speed in a co-simulation master. `system` writes the system files (OSP and SSP),
`run` runs them in libcosim and in FMPy's SSP support and returns time histories.

    from conefmu import cosim
    cone, body = cosim.drop_parameters(mass=5.0)            # case 1, 1 mm above the water
    fmus = cosim.build_fmus("build/fmus")                   # ConeFMU.fmu, DropBody.fmu
    run = cosim.run_libcosim(cone, body, step=1e-5, t_end=4e-3, scheme="corrected",
                             algorithm="fixed", fmus=fmus)
    run.t, run.V, run.z, run.F, run.acc, run.strains["xx_inner"]   # numpy arrays

Not shipped in the FMUs (conefmu.build leaves it out).
"""

from .run import (CoupledRun, build_fmus, free_drop_errors, run_fmpy_iterated, run_fmpy_ssp,
                  run_libcosim, run_libcosim_many, run_osp_config, run_ssp_file)
from .system import (ALGORITHMS, SCHEMES, connections, drop_parameters, ecco_parameters,
                     write_examples)

__all__ = ["CoupledRun", "build_fmus", "free_drop_errors", "run_fmpy_iterated", "run_fmpy_ssp",
           "run_libcosim",
           "run_libcosim_many",
           "run_osp_config",
           "run_ssp_file", "ALGORITHMS", "SCHEMES", "connections", "drop_parameters",
           "ecco_parameters", "write_examples"]
