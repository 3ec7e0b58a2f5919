"""The two executors of the time step agree bit for bit: `step_reference` runs the stages of a
step one after the other on one thread (crate::step), `run` schedules the same stage functions
on the team of threads over chunks, fusing the force, kick and next drift stages
(crate::runtime). On PD, FPM, coupled and adaptive bodies (the examples on their 4,000-node
grids, at least 300 steps, with bonds breaking and nodes switching) damage, displacement,
velocity, node kinds and switch counts must be equal, not close: a fused stage that reorders
one floating-point operation, skips a node or reads a displacement of the wrong buffer shows
up as a difference in the last bits within a few steps, and grows."""

from pathlib import Path

import numpy as np
import pytest

from peripoint.case import load_case
from peripoint.model import build_engine

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
QUIET = {"output.vtu": False, "output.damage_png": False}

# (example, end time [s], what the run must show: bonds broken, nodes switched)
BODIES = [
    ("ha_bobaru_2010_coarse.toml", 30e-6, "breaks"),  # all PD, pairs, general slices too
    ("ha_bobaru_2010_coarse.toml@80x32", 30e-6, "breaks"),  # all PD, pairs, stencils only
    ("fpm_plate_dynamic.toml", None, "fpm"),  # all FPM, massless traction edges
    ("ha_bobaru_2010_model1.toml", 30e-6, "breaks"),  # fixed coupling
    ("ha_bobaru_2010_model2.toml", 30e-6, "switches"),  # adaptive, stretch measure
    ("ha_bobaru_2010_model3.toml", 30e-6, "switches"),  # adaptive, its own settings
]
# Other grids of an example: the coarse plate at dx = 1.25 mm (delta = 3 dx), whose rows of 80
# nodes make every slice a stencil slice (rows of 100 leave slices across two rows, general).
GRIDS = {"80x32": {"discretization.spacing": 1.25e-3, "discretization.horizon": 3.75e-3}}
# The bodies whose bonds are evaluated a pair at a time (crate::pairs): the pure-PD ones.
PAIRS = {"ha_bobaru_2010_coarse.toml", "ha_bobaru_2010_coarse.toml@80x32"}


def _state(engine):
    return (
        engine.switch_counts(),
        engine.node_kind(),
        engine.damage(),
        engine.displacement(),
        engine.velocity(),
    )


def _build(example, end, threads):
    name, _, grid = example.partition("@")
    settings = dict(QUIET, **{"run.threads": threads}, **GRIDS.get(grid, {}))
    if end is not None:
        settings["time.end"] = end
    return build_engine(load_case(EXAMPLES / name, **settings))


@pytest.mark.parametrize(("example", "end", "shows"), BODIES, ids=[b[0] for b in BODIES])
def test_the_team_executor_gives_the_bits_of_the_reference_executor(example, end, shows):
    reference, _grid, d = _build(example, end, 1)
    assert reference.evaluates_pairs == (example in PAIRS)
    steps = d["steps"]
    assert steps >= 300
    reference.step_reference(steps)
    expected = _state(reference)
    counts, _kinds, damage, _u, velocity = expected
    if shows == "breaks":
        assert damage.max() > 0.3
    elif shows == "switches":
        assert counts[0] > 50 and damage.max() > 0.3
    else:
        assert np.abs(velocity).max() > 0
    for threads in (1, 2):
        team, _grid, _d = _build(example, end, threads)
        team.run(steps)
        got = _state(team)
        assert got[0] == expected[0], f"switch counts on {threads} threads"
        for name, a, b in zip(("node kind", "damage", "displacement", "velocity"), expected[1:], got[1:]):
            assert np.array_equal(a, b), f"{name} differs on {threads} threads"
