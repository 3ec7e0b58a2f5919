"""Peripoint: dynamic fracture in 2D solids with bond-based peridynamics (PD, the PMB material),
the meshless Finite Point Method (FPM) for classical elasticity, and the two coupled on one node
cloud: a fixed PD zone, or adaptive switching of FPM nodes to PD ahead of the crack. Explicit
dynamics (PD, FPM or coupled) and elastostatics (FPM or coupled). Quick start::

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
