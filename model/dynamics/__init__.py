"""The ODE systems of the two stages and their loads, in the paper's dimensionless variables."""
