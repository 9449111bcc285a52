"""Drivers that run many simulations: reference models and the dynamic amplification factor
(reference.py), the fidelity plan and `simulate` with a fidelity (fidelity.py), sweeps over
scenes on any executor (sweep.py)."""
