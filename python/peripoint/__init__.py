"""Peripoint: dynamic fracture with bond-based peridynamics (the Finite Point Method coupling
follows). Quick start::

    import peripoint
    case = peripoint.load_case("examples/ha_bobaru_2010.toml", **{"time.end": 10e-6})
    summary = peripoint.run(case, "out/hb")
"""

from .case import Case, load_case
from .errors import CaseError, DivergenceError, PeripointError
from .model import Grid, build_engine
from .runner import run

__all__ = [
    "Case",
    "CaseError",
    "DivergenceError",
    "Grid",
    "PeripointError",
    "build_engine",
    "load_case",
    "run",
]
