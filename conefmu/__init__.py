"""conefmu: the FMI 2.0 co-simulation FMU of the elastic-cone water-entry model, and the CLI.

`conefmu.slaves.cone.ConeFMU` is the pythonfmu slave, built on the plumbing of
`conefmu.fmi`; `conefmu.build.build()` writes the FMU; `conefmu.cli` is the command line.
The physics lives in the separate package `model`.
"""


def __getattr__(name):
    # Lazy: importing pythonfmu is only needed by the FMU itself, not by the CLI's modes.
    if name in ("ConeFMU", "ConeFMUBase"):
        from conefmu.slaves import cone
        return getattr(cone, name)
    raise AttributeError(name)
