"""ASE calculators of cellase: the NumPy network calculator and the LAMMPS one."""

from .lammps import LammpsCalculator
from .network import NetworkCalculator

__all__ = ["LammpsCalculator", "NetworkCalculator"]
