"""ASE calculators of cellase: the NumPy network calculator (and, later, LAMMPS)."""

from .network import NetworkCalculator

__all__ = ["NetworkCalculator"]
