"""conefmu: the FMI 2.0 co-simulation FMU of the elastic-cone water-entry model, and the CLI.

`ConeFMU` (conefmu.slave) is the pythonfmu slave; `conefmu.build.build()` writes the FMU.
The physics lives in the separate package `model`.
"""


def __getattr__(name):
    # Lazy: importing pythonfmu is only needed by the FMU itself, not by the CLI's modes.
    if name in ("ConeFMU", "ConeFMUBase"):
        from conefmu import slave
        return getattr(slave, name)
    raise AttributeError(name)
