"""Network generators: single endothelial cells and monolayers."""

from .cell import endothelial_cell
from .monolayer import monolayer

__all__ = ["endothelial_cell", "monolayer"]
