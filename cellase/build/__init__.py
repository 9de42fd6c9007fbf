"""Network generators: single endothelial cells (and, later, monolayers)."""

from .cell import endothelial_cell

__all__ = ["endothelial_cell"]
