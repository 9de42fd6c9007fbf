"""Fibre classes, parameter sets and input-file loading.

A parameter set is a nested mapping read from a TOML file (``inputs/huvec.toml``
is the default and the reference for every key). :func:`load_params` merges
user overrides onto it key by key and validates the result against
:data:`SCHEMA`: unknown keys, wrong types, NaN and out-of-range values raise an
exception that names the key, the value and what would be valid.

Overrides can be given in three equivalent ways::

    {"min_fibre_length": 0.0}                       # flat leaf name (if unique)
    {"cortex.min_fibre_length": 0.0}                # dotted path
    {"cortex": {"min_fibre_length": 0.0}}           # nested sections

Leaf names that occur in several sections (``K_t``, ``K_c``, ``a`` of each
fibre class) must be given with their section, e.g.
``{"fibres.cortex.K_t": 37.8}``. Values may be Python or NumPy numbers
(``np.float32(0.9)`` is stored as the Python ``0.9``).

Parameters a model does not read
--------------------------------
The schema is one for single cells and monolayers, so a value can be valid
and still have no effect: a junction law or a ``[monolayer]`` section on a
single cell, the ``[membrane]`` polygon keys on a monolayer (whose polygons
come from its tessellation). The network builders know which model they
build, so they are the ones that warn (:class:`UnusedParameterWarning`,
naming every such key; :func:`warn_unused`): the warning comes when the
network is built, not when the parameters are loaded, since a loaded set may
serve either model. A key counts as set when it differs from (or is absent
in) the shipped HUVEC defaults; the shipped inputs raise no warning.

Examples
--------
>>> from cellase.materials import load_params
>>> p = load_params({"fibres.cortex.K_t": 37.8})
>>> p.fibre("cortex")
FibreLaw(K_t=37.8, K_c=2.91, a=0.95)
>>> p["min_fibre_length"]
0.25
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from os import PathLike
from typing import Any

from .checks import as_python_number
from .errors import ParameterError, UnknownParameterError
from .law import CONVENTIONS

__all__ = [
    "FIBRE_CLASSES",
    "NODE_KINDS",
    "SCHEMA",
    "SHIPPED_INPUTS",
    "SIZE_RULES",
    "UNUSED_BY_MODEL",
    "FibreLaw",
    "Parameters",
    "UnusedParameterWarning",
    "default_input_path",
    "fibre_code",
    "load_params",
    "node_kind_code",
    "unused_parameters",
    "warn_unused",
]

#: Fibre (bond) classes; a bond stores the index of its class in this tuple.
FIBRE_CLASSES: tuple[str, ...] = (
    "cortex",
    "ventral_sf",
    "perinuclear_sf",
    "nuclear_actin",
    "membrane",
    "nuclear_membrane",
    "junction",
)

#: Node kinds; a node stores the index of its kind in this tuple. Focal
#: adhesions are cortex nodes with the separate ``fa`` flag set.
NODE_KINDS: tuple[str, ...] = ("cortex", "membrane", "nuclear_membrane")


def fibre_code(name: str) -> int:
    """Index of fibre class *name* in :data:`FIBRE_CLASSES`."""
    try:
        return FIBRE_CLASSES.index(name)
    except ValueError:
        raise ParameterError(
            f"unknown fibre class {name!r}; valid: {', '.join(FIBRE_CLASSES)}"
        ) from None


def node_kind_code(name: str) -> int:
    """Index of node kind *name* in :data:`NODE_KINDS`."""
    try:
        return NODE_KINDS.index(name)
    except ValueError:
        raise ParameterError(
            f"unknown node kind {name!r}; valid: {', '.join(NODE_KINDS)}"
        ) from None


@dataclass(frozen=True)
class FibreLaw:
    """Bilinear law parameters of one fibre class.

    Attributes
    ----------
    K_t, K_c : float
        Tensile and compressive axial stiffness [nN].
    a : float
        Activation (zero-force length / generated length) [-].
    """

    K_t: float
    K_c: float
    a: float


# --------------------------------------------------------------------------
# schema: one entry per leaf, checked by _check_value
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Spec:
    kind: str  # float | int | frange | irange | str | polygon | point | angle
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    doc: str = ""
    required: bool = True  # False: only monolayer inputs define it


def _fibre_specs() -> dict[str, _Spec]:
    out = {}
    for cls in FIBRE_CLASSES:
        req = cls != "junction"  # junctions exist in monolayers only
        out[f"fibres.{cls}.K_t"] = _Spec(
            "float", 0.0, 1e9, doc="tensile stiffness [nN]", required=req
        )
        out[f"fibres.{cls}.K_c"] = _Spec(
            "float", 0.0, 1e9, doc="compressive stiffness [nN]", required=req
        )
        out[f"fibres.{cls}.a"] = _Spec(
            "float", 0.0, 2.0, lo_open=True, doc="activation", required=req
        )
    return out


#: How a random cell polygon gets its size (``membrane.size_rule``): ``"area"`` scales
#: the drawn shape to an area uniform in ``membrane.cell_area_range`` (the default: the
#: reference's ≈ 0.04 FA/µm², SPEC §1); ``"box"`` keeps the six uniform points in the
#: ``polygon_box`` box as drawn (the literal rule; :func:`cellase.build.shape.draw_polygon`).
SIZE_RULES = ("area", "box")

#: Every valid key (dotted path) with its type and range.
SCHEMA: dict[str, _Spec] = {
    "convention": _Spec("str", choices=CONVENTIONS),
    **_fibre_specs(),
    "membrane.polygon": _Spec("polygon"),
    "membrane.polygon_box": _Spec("float", 10.0, 1e4),
    "membrane.n_vertices": _Spec("int", 3, 64),
    "membrane.min_cell_area": _Spec("float", 0.0, 1e8),
    "membrane.size_rule": _Spec("str", choices=SIZE_RULES),
    "membrane.cell_area_range": _Spec("frange", 0.0, 1e8, lo_open=True),
    "nucleus.centre": _Spec("point"),
    "nucleus.angle_deg": _Spec("angle"),
    "nucleus.semi_major_range": _Spec("frange", 0.0, 1e4, lo_open=True),
    "nucleus.semi_minor_range": _Spec("frange", 0.0, 1e4, lo_open=True),
    "nucleus.nucleus_clearance": _Spec("float", 0.0, 1e4),
    "nucleus.nuclear_segment_length": _Spec("float", 0.05, 1e3),
    "nucleus.n_nuclear_actin": _Spec("int", 0, 100000),
    "cortex.poisson_radius": _Spec("float", 0.1, 1e3),
    "cortex.min_fibre_length": _Spec("float", 0.0, 1e3),
    "focal_adhesions.n_fa_range": _Spec("irange", 0, 1e7),
    "focal_adhesions.fa_nucleus_weight": _Spec("float", 0.0, 1.0),
    "ventral_sf.n_ventral_range": _Spec("irange", 0, 1e6),
    "ventral_sf.ventral_min_length": _Spec("float", 0.0, 1e4),
    "perinuclear_sf.n_perinuclear_range": _Spec("irange", 0, 1e6),
    "perinuclear_sf.perinuclear_max_gap": _Spec("float", 0.0, 1e4),
    "perinuclear_sf.perinuclear_min_length": _Spec("float", 0.0, 1e4),
    # monolayers only (inputs/monolayer.toml)
    "monolayer.n_cells": _Spec("int", 1, 10**6, required=False),
    "monolayer.area": _Spec("float", 0.0, 1e12, lo_open=True, required=False),
    "monolayer.delta": _Spec("float", 0.0, 1e4, required=False),
    "monolayer.lloyd_iterations": _Spec("int", 0, 1000, required=False),
}

#: Shipped inputs and the input each is merged onto (None: the root defaults).
SHIPPED_INPUTS: dict[str, str | None] = {"huvec": None, "monolayer": "huvec"}


def _is_number(v: Any) -> bool:
    return as_python_number(v) is not None


def _describe_range(s: _Spec) -> str:
    lo = "(" if s.lo_open else "["
    return f"{lo}{s.lo:g}, {s.hi:g}]"


def _check_number(key: str, v: Any, s: _Spec, integer: bool) -> float | int:
    x = as_python_number(v)  # NumPy scalars become the Python number
    if integer:
        if isinstance(x, float) and x.is_integer():
            x = int(x)
        if not isinstance(x, int):
            raise ParameterError(f"{key} = {v!r} must be an integer in {_describe_range(s)}")
    elif x is None:
        raise ParameterError(f"{key} = {v!r} must be a number in {_describe_range(s)}")
    if isinstance(x, float) and math.isnan(x):
        raise ParameterError(f"{key} is NaN; it must be a number in {_describe_range(s)}")
    too_low = x <= s.lo if s.lo_open else x < s.lo
    if too_low or x > s.hi:
        raise ParameterError(f"{key} = {v!r} is out of range; valid: {_describe_range(s)}")
    return int(x) if integer else float(x)


def _check_value(key: str, v: Any) -> Any:
    s = SCHEMA[key]
    if s.kind in ("float", "int"):
        return _check_number(key, v, s, s.kind == "int")
    if s.kind in ("frange", "irange"):
        if not isinstance(v, list | tuple) or len(v) != 2:
            raise ParameterError(f"{key} = {v!r} must be a pair [low, high]")
        lo, hi = (_check_number(key, x, s, s.kind == "irange") for x in v)
        if lo > hi:
            raise ParameterError(f"{key} = {v!r}: low {lo} is larger than high {hi}")
        return [lo, hi]
    if s.kind == "str":
        if v not in s.choices:
            raise ParameterError(f"{key} = {v!r} is not valid; choose one of {list(s.choices)}")
        return v
    if s.kind == "angle":
        if v == "random":
            return v
        return _check_number(key, v, _Spec("float", -1e6, 1e6), False)
    if s.kind in ("point", "polygon"):
        if v == "random":
            return v
        pts = [v] if s.kind == "point" else v
        ok = isinstance(pts, list | tuple) and len(pts) >= (1 if s.kind == "point" else 3)
        ok = ok and all(
            isinstance(p, list | tuple)
            and len(p) == 2
            and all(_is_number(x) and math.isfinite(x) for x in p)
            for p in pts
        )
        if not ok:
            want = "[x, y]" if s.kind == "point" else "a list of >= 3 vertices [[x, y], ...]"
            raise ParameterError(f'{key} = {v!r} must be "random" or {want} of finite numbers')
        out = [[float(as_python_number(x)) for x in p] for p in pts]
        return out[0] if s.kind == "point" else out
    raise AssertionError(s.kind)  # pragma: no cover


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for k, v in tree.items():
        path = f"{prefix}{k}"
        if isinstance(v, Mapping):
            flat.update(_flatten(v, path + "."))
        else:
            flat[path] = v
    return flat


def _resolve_key(key: str, valid: Mapping[str, Any]) -> str:
    if key in valid:
        return key
    matches = [p for p in valid if p.rsplit(".", 1)[-1] == key or p.endswith("." + key)]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise UnknownParameterError(
            f"parameter {key!r} is ambiguous; give one of: {', '.join(sorted(matches))}"
        )
    raise UnknownParameterError(
        f"unknown parameter {key!r}; valid keys: {', '.join(sorted(valid))}"
    )


class Parameters(Mapping[str, Any]):
    """A validated, read-only parameter set.

    Behaves as a mapping from dotted paths (``"cortex.min_fibre_length"``) to
    values; lookups also accept unique leaf names (``"min_fibre_length"``).
    Use :func:`load_params` to make one.
    """

    def __init__(self, flat: Mapping[str, Any], source: str = "<dict>"):
        self._flat = dict(flat)
        self.source = source

    def __getitem__(self, key: str) -> Any:
        return copy.deepcopy(self._flat[_resolve_key(key, self._flat)])

    def __iter__(self) -> Iterator[str]:
        return iter(self._flat)

    def __len__(self) -> int:
        return len(self._flat)

    def __repr__(self) -> str:
        return f"Parameters({len(self)} keys from {self.source})"

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Parameters):
            return self._flat == other._flat
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    @property
    def convention(self) -> str:
        """Energy convention of the fibre law (see :mod:`cellase.law`)."""
        return self._flat["convention"]

    def fibre(self, cls: str) -> FibreLaw:
        """The law parameters of fibre class *cls*."""
        if f"fibres.{cls}.K_t" not in self._flat:
            fibre_code(cls)  # raises for an unknown class name
            hint = " (monolayer inputs define it: inputs/monolayer.toml)" * (cls == "junction")
            raise ParameterError(f"fibre class {cls!r} has no parameters in {self.source}{hint}")
        return FibreLaw(*(self._flat[f"fibres.{cls}.{k}"] for k in ("K_t", "K_c", "a")))

    def to_dict(self) -> dict[str, Any]:
        """The nested-section form (as in the TOML file)."""
        tree: dict[str, Any] = {}
        for path, v in self._flat.items():
            node = tree
            *heads, leaf = path.split(".")
            for h in heads:
                node = node.setdefault(h, {})
            node[leaf] = copy.deepcopy(v)
        return tree

    def replace(self, overrides: Mapping[str, Any] | None) -> Parameters:
        """A new parameter set with *overrides* applied (validated)."""
        _check_overrides(overrides)
        flat = dict(self._flat)
        for key, v in _flatten(overrides or {}).items():
            path = _resolve_key(key, SCHEMA)
            flat[path] = _check_value(path, v)
        return Parameters(flat, self.source)


def default_input_path(name: str = "huvec") -> str:
    """Path of a shipped input file (``huvec``, ...), installed with the package."""
    ref = resources.files("cellase") / "inputs" / f"{name}.toml"
    if not ref.is_file():
        raise ParameterError(
            f"no shipped input named {name!r}; valid: {', '.join(SHIPPED_INPUTS)}"
        )
    return str(ref)


def _check_overrides(overrides: Any) -> None:
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ParameterError(
            f"overrides = {overrides!r} ({type(overrides).__name__}); expected a mapping "
            "of parameter overrides ({key: value, ...}) or None"
        )


def _read_toml(path: str | PathLike) -> dict[str, Any]:
    if os.path.isdir(path):
        raise ParameterError(
            f"{os.fspath(path)} is a directory; expected a TOML input file "
            "(e.g. inputs/huvec.toml)"
        )
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None


def _shipped(name: str) -> Parameters:
    """The defaults of shipped input *name*, merged onto the input it builds on."""
    if name not in SHIPPED_INPUTS:
        raise ParameterError(
            f"no shipped input named {name!r}; valid: {', '.join(SHIPPED_INPUTS)}"
        )
    path = default_input_path(name)
    parent = SHIPPED_INPUTS[name]
    if parent is not None:
        return Parameters(_shipped(parent)._flat, path).replace(_read_toml(path))
    raw = _flatten(_read_toml(path))
    missing = {k for k, s in SCHEMA.items() if s.required} - set(raw)
    if missing:  # pragma: no cover - guards the shipped file against the schema
        raise ParameterError(f"{path} lacks keys {sorted(missing)}")
    return Parameters({k: _check_value(_resolve_key(k, SCHEMA), v) for k, v in raw.items()}, path)


def load_params(
    params: Parameters | Mapping[str, Any] | str | PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    base: str = "huvec",
) -> Parameters:
    """Load and validate a parameter set.

    Parameters
    ----------
    params : Parameters, mapping, path or None
        ``None``: the defaults of the shipped input *base*. A mapping:
        overrides applied to those defaults (flat, dotted or nested keys). A
        path: a TOML input file, merged onto the defaults (a file need only
        list what differs).
    overrides : mapping, optional
        Further overrides applied last.
    base : {"huvec", "monolayer"}
        Shipped input whose defaults are completed: ``"monolayer"`` (the
        builder of monolayers uses it) is ``inputs/monolayer.toml`` merged
        onto ``inputs/huvec.toml``; it adds the ``monolayer`` section and the
        ``junction`` fibre class.

    Raises
    ------
    UnknownParameterError
        A key that is not in :data:`SCHEMA` (or an ambiguous leaf name).
    ParameterError
        A value of the wrong type, NaN, or out of range; *params* of another
        kind than the four above (an int, bool, float, bytes, list, ...: an
        int would otherwise be opened as a file descriptor) or a directory;
        *overrides* that is not a mapping.
    FileNotFoundError
        *params* names a file that does not exist.

    Examples
    --------
    >>> from cellase.materials import load_params
    >>> load_params(base="monolayer")["monolayer.n_cells"]
    203
    >>> load_params(1)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: params = 1 (int) is not a parameter source; expected ...
    """
    if params is not None and not isinstance(params, Parameters | Mapping | str | PathLike):
        raise ParameterError(
            f"params = {params!r} ({type(params).__name__}) is not a parameter source; "
            "expected a mapping of overrides, a path to a TOML input file (str or "
            "os.PathLike), a Parameters set (from load_params) or None"
        )
    _check_overrides(overrides)
    defaults = _shipped(base)
    if isinstance(params, Parameters):
        # complete a set made for another base (e.g. huvec keys given to a monolayer)
        extra = {k: v for k, v in defaults._flat.items() if k not in params._flat}
        if extra:
            params = Parameters({**extra, **params._flat}, params.source)
        return params.replace(overrides)
    if params is None:
        out = defaults
    elif isinstance(params, Mapping):
        out = defaults.replace(params)
    else:
        out = Parameters(defaults._flat, str(params)).replace(_read_toml(params))
    return out.replace(overrides)


# --------------------------------------------------------------------------
# parameters a model does not read
# --------------------------------------------------------------------------


class UnusedParameterWarning(UserWarning):
    """A parameter is set that the network being built does not read (no effect)."""


#: Keys (dotted prefixes) that each network model does not read, and why.
UNUSED_BY_MODEL: dict[str, tuple[tuple[str, ...], str]] = {
    "cell": (
        ("fibres.junction.", "monolayer."),
        "a single cell has no junctions and no tessellation (cellase.build.monolayer "
        "builds monolayers)",
    ),
    "monolayer": (
        ("membrane.",),
        "a monolayer's cell polygons come from its tessellation ([monolayer]), not from "
        "[membrane]",
    ),
}


def unused_parameters(params: Parameters, model: str) -> list[str]:
    """Keys of *params* that are set but that *model* ("cell" or "monolayer") does not read.

    A key is set when it is absent from the shipped HUVEC defaults or differs
    from them (see the module docstring).

    Examples
    --------
    >>> unused_parameters(load_params({"fibres.cortex.K_t": 40.0}), "cell")
    []
    >>> unused_parameters(load_params({"membrane.n_vertices": 5}), "monolayer")
    ['membrane.n_vertices']
    """
    if model not in UNUSED_BY_MODEL:
        raise ParameterError(f"model = {model!r}; expected one of {sorted(UNUSED_BY_MODEL)}")
    prefixes = UNUSED_BY_MODEL[model][0]
    defaults = _shipped("huvec")._flat
    return sorted(
        k
        for k, v in params._flat.items()
        if k.startswith(prefixes) and (k not in defaults or v != defaults[k])
    )


def warn_unused(params: Parameters, model: str, stacklevel: int = 2) -> list[str]:
    """Warn (:class:`UnusedParameterWarning`) about :func:`unused_parameters`; return them.

    *stacklevel* as for :func:`warnings.warn`, counted from the caller of
    this function.
    """
    keys = unused_parameters(params, model)
    if keys:
        verb = "is" if len(keys) == 1 else "are"
        warnings.warn(
            f"{', '.join(keys)} {verb} set in {params.source} but not used: "
            f"{UNUSED_BY_MODEL[model][1]}; the value has no effect",
            UnusedParameterWarning,
            stacklevel=stacklevel + 1,
        )
    return keys
