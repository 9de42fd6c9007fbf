"""One case of an experiment: a cell (of one variant) in one load case, computed end to end.

:class:`Case` says what to compute — picklable, it is what a worker
receives; :func:`execute` computes it (build the network, draw per-bond
variability, couple it to the substrate, replay virtual TFM) and returns
the :class:`~cellase.experiment.records.CaseRecord` that the store writes.
The main job and the study make their cases the same way, so a study's
control equals the main job for the same seed.

Seeds
-----
Cell i is built with seed ``seed + i`` in every variant; the marker sets of
a case come from ``SeedSequence((seed, i, round(ε · 10⁶)))`` and the
per-bond draw from ``SeedSequence((seed, i, crc32(variant)))`` (common
random numbers: differences between variants are not sampling noise).

Examples
--------
>>> case = Case(Variant("main"), cell=0, cell_seed=0, area_strain=0.1)
>>> case.key, type(make_substrate("layer")).__name__
('main/cell_000/area_strain_0.1', 'Layer')
"""

from __future__ import annotations

import os
import time
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..checks import check_seed
from ..errors import ParameterError
from ..tfm.pipeline import TFMOptions, TFMResult, virtual_tfm
from .records import CaseRecord, TableRow, case_name, case_record

__all__ = [
    "BUNWARPJ_REGISTRATION",
    "DEFAULT_SUBSTRATE",
    "PROTOCOLS",
    "REFERENCE_LM_ITERATIONS",
    "SUBSTRATES",
    "Case",
    "Variant",
    "apply_cov",
    "case_seed",
    "cov_seed",
    "execute",
    "check_protocol",
    "make_substrate",
    "reference_options",
    "run_case",
]

#: Substrate names of the CLI → constructor (default: "layer", chosen by benchmarks/substrates.py).
SUBSTRATES = {
    "layer": ("Layer", {}),
    "halfspace": ("HalfSpace", {}),
    "fe": ("FEBlock", {}),
    "fe-neo-hookean": ("FEBlock", {"material": "neo-hookean"}),
}
DEFAULT_SUBSTRATE = "layer"
#: Coupling schemes a job may name (:func:`cellase.couple`).
METHODS = ("monolithic", "lm")


def make_substrate(name):
    """A substrate model from its CLI name (:data:`SUBSTRATES`) or a model instance."""
    from .. import substrate as sub

    if isinstance(name, sub.SubstrateModel):
        return name
    if name not in SUBSTRATES:
        raise ParameterError(f"substrate = {name!r}; expected one of {sorted(SUBSTRATES)}")
    cls, kwargs = SUBSTRATES[name]
    return getattr(sub, cls)(**kwargs)


def check_method(method) -> str:
    """A coupling scheme name of :data:`METHODS`, else ParameterError."""
    if method not in METHODS:
        raise ParameterError(f"method = {method!r}; expected 'monolithic' or 'lm'")
    return method


#: How a case is computed (``--protocol``): ``"exact"`` — cellase's default, the exact
#: coupled equilibrium measured with cellase's registration and random markers;
#: ``"reference"`` — the published procedure where it differs (:func:`reference_options`).
PROTOCOLS = ("exact", "reference")
#: LM iterations of the reference protocol's coupling (SPEC §6: the reference stopped at 10).
REFERENCE_LM_ITERATIONS = 10
#: bUnwarpJ's default weights (its plugin's dialog: divergence 0, curl 0, landmarks 0,
#: image 1, consistency 10, stop threshold 0.01; "accurate", i.e. bidirectional, mode),
#: in :func:`cellase.tfm.registration.register`'s terms. Its default final deformation is
#: "fine" (4 × 4); the reference chose "very fine" (8 × 8, the ``intervals`` default).
BUNWARPJ_REGISTRATION = {"consistency_weight": 10.0, "divergence_weight": 0.0, "curl_weight": 0.0}


def check_protocol(protocol, method=None) -> tuple[str, str]:
    """``(protocol, method)`` checked: the reference protocol couples with ``"lm"``.

    ``method=None`` means the protocol's scheme (``"monolithic"`` for
    ``"exact"``, ``"lm"`` for ``"reference"``).

    Examples
    --------
    >>> check_protocol("reference")
    ('reference', 'lm')
    >>> check_protocol("reference", "monolithic")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: protocol = 'reference' couples with method = 'lm' (the \
reference's 10 LM iterations), not 'monolithic'; omit method
    """
    if protocol not in PROTOCOLS:
        raise ParameterError(f"protocol = {protocol!r}; expected one of {list(PROTOCOLS)}")
    if method is None:
        return protocol, ("lm" if protocol == "reference" else "monolithic")
    method = check_method(method)
    if protocol == "reference" and method != "lm":
        raise ParameterError(
            f"protocol = 'reference' couples with method = 'lm' (the reference's "
            f"{REFERENCE_LM_ITERATIONS} LM iterations), not {method!r}; omit method"
        )
    return protocol, method


def reference_options(options: TFMOptions) -> TFMOptions:
    """The reference protocol's TFM settings on top of *options*.

    Markers at the nodes of a 1 µm surface mesh (``markers="mesh-nodes"``)
    and bUnwarpJ's default weights (:data:`BUNWARPJ_REGISTRATION`: inverse
    consistency on); registration keys set in *options* win.

    Examples
    --------
    >>> o = reference_options(TFMOptions(registration={"curl_weight": 0.1}))
    >>> o.markers, o.registration["consistency_weight"], o.registration["curl_weight"]
    ('mesh-nodes', 10.0, 0.1)
    """
    registration = {**BUNWARPJ_REGISTRATION, **options.registration}
    return options.replace(markers="mesh-nodes", registration=registration)


@dataclass(frozen=True)
class Variant:
    """One parameter set: overrides of the input and per-class CoV of K_t, K_c."""

    name: str
    overrides: dict[str, Any] = field(default_factory=dict)
    cov: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"name": self.name, "overrides": dict(self.overrides), "cov": dict(self.cov)}


@dataclass(frozen=True)
class Case:
    """One case: a variant, a cell, a load case, and how to compute it (picklable).

    Attributes
    ----------
    variant : Variant
    cell : int
        Cell index i.
    cell_seed : int
        Seed of the network (``seed + i``).
    area_strain : float
        Load case ε_A.
    seed : int
        The job's base seed (marker sets, per-bond draws).
    input : path, mapping or None
        Cell input (default: the shipped HUVEC input).
    substrate : str or SubstrateModel
    method : str
        Coupling scheme.
    options : TFMOptions
        The virtual TFM settings.
    protocol : {"exact", "reference"}
        :data:`PROTOCOLS` (:func:`run_case`).
    """

    variant: Variant
    cell: int
    cell_seed: int
    area_strain: float
    seed: int = 0
    input: Any = None
    substrate: Any = DEFAULT_SUBSTRATE
    method: str = "monolithic"
    options: TFMOptions = field(default_factory=TFMOptions)
    protocol: str = "exact"

    @property
    def key(self) -> str:
        """``variant/cell_NNN/area_strain_ε``: the case's name."""
        return f"{self.variant.name}/cell_{self.cell:03d}/{case_name(self.area_strain)}"


def apply_cov(atoms, cov: Mapping[str, float], seed) -> None:
    """Draw each bond's K_t, K_c of the given classes with a coefficient of variation.

    ``K = K̄ (1 + CoV z)`` with one standard normal z per bond for both
    K_t and K_c, negatives set to 0 (SPEC §8), in place.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build import endothelial_cell
    >>> from cellase.topology import get_bonds
    >>> cell = endothelial_cell(seed=1)
    >>> apply_cov(cell, {"cortex": 0.3}, seed=0)
    >>> b = get_bonds(cell)
    >>> cortex = b.fibre_class == 0
    >>> k = b.k_t[cortex]
    >>> round(float(k.std() / k.mean()), 1), bool(np.allclose(b.k_c[cortex], 0.1 * k))
    (0.3, True)
    """
    from ..materials import FIBRE_CLASSES
    from ..topology import get_bonds, update_bonds

    if not cov:
        return
    b = get_bonds(atoms)
    rng = np.random.default_rng(check_seed(seed))
    z = rng.standard_normal(len(b.k_t))  # one draw per bond, whatever the classes
    k_t = np.array(b.k_t, dtype=float)
    k_c = np.array(b.k_c, dtype=float)
    for cls, c in cov.items():
        sel = b.fibre_class == FIBRE_CLASSES.index(cls)
        factor = np.maximum(1.0 + c * z[sel], 0.0)
        k_t[sel] *= factor
        k_c[sel] *= factor
    update_bonds(atoms, k_t=k_t, k_c=k_c)


def cov_seed(case: Case) -> np.random.SeedSequence:
    """Seed of a case's per-bond draw: the job seed, the cell and the variant, not ε."""
    return np.random.SeedSequence((case.seed, case.cell, zlib.crc32(case.variant.name.encode())))


def case_seed(case: Case) -> np.random.SeedSequence:
    """Seed of a case's marker sets: the job seed, the cell and the load case."""
    return np.random.SeedSequence((case.seed, case.cell, round(case.area_strain * 1e6)))


def run_case(
    cell,
    area_strain: float,
    substrate,
    *,
    seed,
    method: str = "monolithic",
    options: TFMOptions | None = None,
    protocol: str = "exact",
) -> tuple[Any, TFMResult, float]:
    """Couple one cell at one area strain and replay TFM on it.

    ``protocol="exact"``: the coupled equilibrium (``method``) through
    *options*. ``protocol="reference"``: the state after
    :data:`REFERENCE_LM_ITERATIONS` iterations of the reference LM scheme,
    through :func:`reference_options`; and, to show how far that lies from
    the exact procedure, the direct Δε_A of the exact (monolithic)
    equilibrium with the same regions and basis.

    Returns ``(coupled, tfm, exact)``: the :class:`~cellase.CoupledResult`,
    the :class:`~cellase.tfm.TFMResult` (its ``timings`` start with
    ``couple``) and that exact direct Δε_A (NaN for ``"exact"``).
    """
    from ..coupling import couple

    options = TFMOptions() if options is None else options
    t0 = time.perf_counter()
    exact = float("nan")
    if protocol == "reference":
        coupled = couple(
            cell, substrate, area_strain, method="lm", max_iter=REFERENCE_LM_ITERATIONS
        )
        t_couple = time.perf_counter() - t0
        t0 = time.perf_counter()
        # the same uncoupled start and bound substrate: nothing computed twice
        mono = couple(cell, coupled.substrate, area_strain=area_strain, start=coupled.start)
        direct = options.replace(images=False, traction=False, direct=True)
        exact = virtual_tfm(mono, direct, seed=seed).delta_eps_A_direct
        t_exact = time.perf_counter() - t0
        tfm = virtual_tfm(coupled, reference_options(options), seed=seed)
        tfm.timings = {"couple": t_couple, "exact": t_exact, **tfm.timings}
        return coupled, tfm, exact
    coupled = couple(cell, substrate, area_strain=area_strain, method=method)
    t_couple = time.perf_counter() - t0
    tfm = virtual_tfm(coupled, options, seed=seed)
    tfm.timings = {"couple": t_couple, **tfm.timings}
    return coupled, tfm, exact


def execute(case: Case) -> CaseRecord:
    """Compute one case (in whatever process the executor chose); return its record.

    The case runs with one BLAS / OpenMP thread in every process (this one, a
    pool's worker, a Dask worker), so its numbers do not depend on where it ran:
    a multi-threaded BLAS sums in another order and moves results by ulps.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _execute(case)


def _execute(case: Case) -> CaseRecord:
    from ..build import endothelial_cell
    from ..materials import load_params
    from ..topology import summary

    t0 = time.perf_counter()
    params = load_params(case.input, overrides=case.variant.overrides)
    cell = endothelial_cell(params=params, seed=case.cell_seed)
    apply_cov(cell, case.variant.cov, cov_seed(case))
    t_gen = time.perf_counter() - t0
    coupled, tfm, exact = run_case(
        cell,
        case.area_strain,
        make_substrate(case.substrate),
        seed=case_seed(case),
        method=case.method,
        options=case.options,
        protocol=case.protocol,
    )
    tfm.timings = {"generation": t_gen, **tfm.timings}
    info = summary(cell)
    n_sf = info["fibres"].get("ventral_sf", 0) + info["fibres"].get("perinuclear_sf", 0)
    row = TableRow(
        cell=case.cell,
        seed=case.cell_seed,
        n_fa=len(coupled.fa_indices),
        n_sf=n_sf,
        area_strain=float(case.area_strain),
        converged=bool(coupled.converged),
        R_cell=float(coupled.R_cell),
        mean_fa_force=float(coupled.mean_fa_force),
        strain_energy=float(coupled.strain_energy),
        contractile_moment=float(coupled.contractile_moment),
        delta_eps_A=tfm.delta_eps_A,
        delta_eps_A_spread=tfm.delta_eps_A_spread,
        delta_eps_A_direct=tfm.delta_eps_A_direct,
        wall_time=float(sum(tfm.timings.values())),
        variant=case.variant.name,
        delta_eps_A_exact=exact,
        delta_eps_A_robust=tfm.delta_eps_A_robust,
        delta_eps_A_robust_direct=tfm.delta_eps_A_robust_direct,
    )
    return case_record(coupled, tfm, row, built=cell, pid=os.getpid())
