"""Exceptions raised by cellase.

Every exception names the offending value and what would be valid. They derive
from the built-in exception a caller would naturally catch (``ValueError`` for
bad values, ``KeyError`` for unknown keys) so that generic code keeps working.
"""

from __future__ import annotations


class CellaseError(Exception):
    """Base class of every error raised by cellase."""


class ParameterError(CellaseError, ValueError):
    """A parameter value is out of range, of the wrong type, or NaN."""


def missing_backend(what: str, name: str, needs: str, install: str) -> ParameterError:
    """The error for a backend asked for whose package or library is missing.

    Examples
    --------
    >>> print(missing_backend("solver", "amg", "pyamg", "pip install pyamg"))
    solver = 'amg' needs pyamg (pip install pyamg); valid here: 'auto', 'superlu'
    """
    return ParameterError(
        f"{what} = {name!r} needs {needs} ({install}); valid here: 'auto', 'superlu'"
    )


class UnknownParameterError(CellaseError, KeyError):
    """An input names a parameter that does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class GeometryError(CellaseError, ValueError):
    """A geometric input is invalid (non-convex polygon, nucleus outside the cell, ...)."""


class TopologyError(CellaseError, ValueError):
    """Bond topology is missing, inconsistent or degenerate."""


class ConvergenceError(CellaseError, RuntimeError):
    """A solver did not reach the requested tolerance."""


class FileFormatError(CellaseError, ValueError):
    """A file is not a cellase network file, is damaged, or has an unknown format version."""


class NotPositiveDefiniteError(CellaseError, ArithmeticError, RuntimeError):
    """A matrix that should be symmetric positive definite is not (or is exactly singular).

    An ``ArithmeticError`` (as the FE block's former private error) and a
    ``RuntimeError`` (as SuperLU's "exactly singular"), so that existing
    ``except`` clauses for either keep catching it.
    """


class Interrupted(KeyboardInterrupt):
    """A job stopped by the user (Ctrl-C, SIGINT); the message says what was saved.

    A ``KeyboardInterrupt``, so that code which stops on Ctrl-C still does.
    """
