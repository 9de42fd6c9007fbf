"""Parameter studies (SPEC §8): ``cellase.study.run``, ``cellase.study.load``, ``Study``.

The study is one front end of the experiment layer; it lives in
:mod:`cellase.experiment.study` (file format, rules, layout), and this module
keeps its documented names where users find them.

Examples
--------
>>> from cellase.study import Study
>>> s = Study.from_mapping({"cells": 1, "area_strains": [0.0], "variants": {"control": {}}})
>>> [r.key for r in s.runs()]
['control/cell_000/area_strain_0']
"""

from .experiment.case import Case, Variant, apply_cov, cov_seed, execute
from .experiment.study import RunSpec, Study, load, run, write_outputs
from .experiment.tables import StudySummary

__all__ = [
    "Case",
    "RunSpec",
    "Study",
    "StudySummary",
    "Variant",
    "apply_cov",
    "cov_seed",
    "execute",
    "load",
    "run",
    "write_outputs",
]
