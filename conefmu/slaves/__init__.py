"""The FMU slaves: thin adapters from FMI variables to `model` objects and back."""
