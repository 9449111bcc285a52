"""Physical inputs of the problem and the dimensionless groups of §2.

Implements the scales (2.9a-f), (2.10a-d) and the parameters (2.16a-d) of the paper, with
the force scale corrected (NOTES erratum 1): pressure scale rho V^2 / sin(beta) times
area scale R^2 gives rho V^2 R^2 / sin(beta), not the printed rho V^2 R^2 of (3.44).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

from .checks import check_finite_positive, check_real

__all__ = ["Cone", "INPUTS"]

BETA_MAX = math.radians(30.0)


# The inputs, for every table of them (the CLI's options, the sweep's columns): field, SI
# unit, what it is, and the range where it is narrower than "> 0".
INPUTS = (
    ("h", "m", "shell thickness", "0 < h < R"),
    ("beta", "rad", "deadrise angle", "0 < beta <= 30 deg"),
    ("V", "m/s", "entry speed", ""),
    ("R", "m", "length of the cone generator", ""),
    ("E", "Pa", "Young's modulus of the shell", ""),
    ("rho_s", "kg/m^3", "density of the shell", ""),
    ("nu", "1", "Poisson ratio", "0 < nu < 0.5"),
    ("rho", "kg/m^3", "density of the liquid", ""),
)
_UNITS = {name: unit for name, unit, _, _ in INPUTS if name != "nu"}
# Derived groups that must come out as finite positive floats (inputs many decades apart can
# overflow or underflow them, e.g. V = 1e200 m/s).
_DERIVED = ("alpha", "gamma", "delta", "T_sc", "w_scale", "p_scale", "F_scale",
            "strain_scale", "omega_scale")


@dataclass(frozen=True)
class Cone:
    """An elastic conical shell entering water at constant speed (SI units throughout).

    Defaults are the paper's case 2 (Malenica et al. 2022): steel, h = 1 cm, R = 1 m,
    beta = 10 deg, V = 12 m/s.
    """

    h: float = 0.01
    """shell thickness [m], 0 < h < R"""
    beta: float = math.radians(10.0)
    """deadrise angle [rad], 0 < beta <= 30 deg (Wagner theory needs small beta)"""
    V: float = 12.0
    """entry speed [m/s], > 0"""
    R: float = 1.0
    """length of the cone generator [m], > 0"""
    E: float = 2.1e11
    """Young's modulus of the shell [Pa], > 0"""
    rho_s: float = 7850.0
    """density of the shell material [kg/m^3], > 0"""
    nu: float = 0.3
    """Poisson ratio [1], 0 < nu < 0.5"""
    rho: float = 1000.0
    """density of the liquid [kg/m^3], > 0"""

    def __post_init__(self):
        for f in fields(self):
            if f.name == "nu":
                continue
            object.__setattr__(self, f.name,
                               check_finite_positive(f.name, getattr(self, f.name),
                                                      _UNITS[f.name]))
        nu = check_real("nu", self.nu, "in (0, 0.5)")
        if not (0.0 < nu < 0.5):
            raise ValueError(f"nu must be in (0, 0.5), got {self.nu!r}")
        object.__setattr__(self, "nu", nu)
        if self.beta > BETA_MAX * (1 + 1e-12):
            raise ValueError(
                f"beta must be in (0, {BETA_MAX:.6f}] rad, i.e. (0, 30] deg, got {self.beta!r} rad "
                f"({math.degrees(self.beta):.3g} deg); note beta is in radians"
            )
        if self.h >= self.R:
            raise ValueError(f"h must be smaller than R = {self.R} m, got h = {self.h} m")
        for name in _DERIVED:
            try:
                value = getattr(self, name)
            except (OverflowError, ZeroDivisionError, ValueError):
                value = math.inf
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"the inputs are too far apart in magnitude: the derived group {name} = "
                    f"{value!r} is not a finite number > 0 (h = {self.h!r} m, beta = "
                    f"{self.beta!r} rad, V = {self.V!r} m/s, R = {self.R!r} m, E = {self.E!r} Pa, "
                    f"rho_s = {self.rho_s!r} kg/m^3, nu = {self.nu!r}, rho = {self.rho!r} kg/m^3)")
        # The Wagner model assumes a small deadrise angle and the shell theory a thin wall.
        if self.beta > math.radians(20.0):
            warnings.warn(
                f"beta = {math.degrees(self.beta):.1f} deg is above 20 deg: Wagner theory "
                "loses accuracy for large deadrise angles", stacklevel=3)
        if self.h / self.R > 0.05:
            warnings.warn(
                f"h/R = {self.h / self.R:.3g} is above 0.05: thin-shell theory loses accuracy",
                stacklevel=3)

    # ----------------------------------------------------------------- presets
    @classmethod
    def case1(cls, **changes) -> "Cone":
        """Paper case 1 (Scolan 2004): aluminium, h = 1.5 mm, R = 12.8 cm, beta = 6 deg,
        V = 8.28 m/s."""
        base = cls(h=1.5e-3, beta=math.radians(6.0), V=8.28, R=0.128, E=1.2e11,
                   rho_s=2700.0, nu=0.3, rho=1000.0)
        return replace(base, **changes)

    @classmethod
    def case2(cls, V: float = 12.0, **changes) -> "Cone":
        """Paper case 2 (Malenica et al. 2022): steel, h = 1 cm, R = 1 m, beta = 10 deg."""
        return replace(cls(V=V), **changes)

    def replace(self, **changes) -> "Cone":
        return replace(self, **changes)

    # ------------------------------------------------------ material groups
    @property
    def c_p(self) -> float:
        """speed of pressure waves in the shell material sqrt(E/rho_s) [m/s]"""
        return math.sqrt(self.E / self.rho_s)

    @property
    def D(self) -> float:
        """flexural rigidity E h^3 / (12 (1 - nu^2)) [N m] (2.6b)"""
        return self.E * self.h**3 / (12.0 * (1.0 - self.nu**2))

    # ------------------------------------------------ dimensionless groups
    @property
    def alpha(self) -> float:
        """alpha = 12 (1 - nu^2) (V R / (c_p h sin beta))^2 (2.16a)"""
        return 12.0 * (1.0 - self.nu**2) * (
            self.V * self.R / (self.c_p * self.h * math.sin(self.beta)))**2

    @property
    def gamma(self) -> float:
        """gamma = rho R / (rho_s h) (2.16b)"""
        return self.rho * self.R / (self.rho_s * self.h)

    @property
    def delta(self) -> float:
        """delta = 12 tan^2(beta) R^2 / h^2 (2.16c): the membrane stiffness of the cone"""
        return 12.0 * math.tan(self.beta)**2 * self.R**2 / self.h**2

    @property
    def eps(self) -> float:
        """epsilon = (h/R)^2 / 12 (2.16d), neglected in (2.14)"""
        return (self.h / self.R)**2 / 12.0

    # ------------------------------------------------------------ scales
    @property
    def T_sc(self) -> float:
        """time scale R sin(beta) / V [s] (2.10d)"""
        return self.R * math.sin(self.beta) / self.V

    @property
    def w_scale(self) -> float:
        """scale of the normal deflection V T_sc = R sin(beta) [m] (2.9e)"""
        return self.V * self.T_sc

    @property
    def u_scale(self) -> float:
        """scale of the tangential displacement V T_sc tan(beta) [m] (2.9f)"""
        return self.V * self.T_sc * math.tan(self.beta)

    @property
    def p_scale(self) -> float:
        """pressure scale rho V^2 / sin(beta) [Pa] (2.10b)"""
        return self.rho * self.V**2 / math.sin(self.beta)

    @property
    def F_scale(self) -> float:
        """force scale rho V^2 R^2 / sin(beta) [N] (NOTES erratum 1, not the printed rho V^2 R^2)"""
        return self.p_scale * self.R**2

    @property
    def strain_scale(self) -> float:
        """strain scale eps_sc = h sin(beta) / (2 R) [1] (2.19)"""
        return self.h * math.sin(self.beta) / (2.0 * self.R)

    @property
    def omega_scale(self) -> float:
        """sqrt(D / (rho_s h R^4)) [rad/s]: omega_n = sqrt(mu_n) times this (§3.2)"""
        return math.sqrt(self.D / (self.rho_s * self.h * self.R**4))

    @property
    def T_impact(self) -> float:
        """duration of the impact stage of a rigid cone, pi R sin(beta) / (4 V) [s]"""
        return math.pi / 4.0 * self.T_sc
