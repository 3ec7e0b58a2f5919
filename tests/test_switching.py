"""Adaptive switching FPM -> PD (issue 5; SPEC 3.3): energy through switches, determinism, the
case-file keys, and Models II and III of the seed against the all-PD run on the 4242-node grid."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import tomllib

import peripoint
from peripoint.case import validate
from peripoint.errors import CaseError
from peripoint.model import build_engine

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"


def vibrating_plate(threads=2, enabled=True, chi=0.3, steps=800):
    """40 x 20 mm plate (dx = 0.5 mm, delta = 1.5 mm), edges held, PD in a 20 x 20-node block
    at the centre, no breaking."""
    return validate(
        {
            "case": {"name": "switch_energy"},
            "model": {"kind": "coupled"},
            "geometry": {"x": [0.0, 0.04], "y": [0.0, 0.02]},
            "discretization": {"nodes": [81, 41], "centring": "vertex", "horizon": 1.5e-3},
            "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
            "pd_zone": [{"x": [0.01525, 0.02475], "y": [0.00525, 0.01475]}],
            "switching": {"enabled": enabled, "chi": chi, "check_every": 1},
            "constraint": [{"edge": e, "displacement": 0.0} for e in ("top", "bottom", "left", "right")],
            "time": {"steps": steps, "dt": 25e-9},
            "output": {"energy_every": 5},
            "run": {"breaking": False, "threads": threads},
        }
    )


def energy_history(enabled: bool):
    """Kinetic + elastic energy every 5 steps of a standing wave whose strain peaks at the plate
    centre, and the switch count at each sample."""
    engine, grid, _ = build_engine(vibrating_plate(enabled=enabled))
    x = grid.positions
    v = np.zeros_like(x)
    v[:, 0] = 6.0 * np.sin(2 * np.pi * x[:, 0] / 0.04) * np.sin(np.pi * x[:, 1] / 0.02)
    engine.set_velocity(v)
    engine.take_energy_history()
    pd_initial = float((engine.node_kind() == 0).mean())
    totals, counts = [], []
    for _ in range(160):
        engine.run(5)
        h = engine.take_energy_history()
        totals.append(h[-1, 2] + h[-1, 3])
        counts.append(engine.switch_counts()[0])
    return np.array(totals), counts, pd_initial, float((engine.node_kind() == 0).mean())


def test_switching_mid_run_keeps_the_total_energy():
    """The PD zone grows from 11 % to 23 % while the plate vibrates, and kinetic + elastic
    energy stays within 1 % of its value before the first switch (no bonds break; displacement
    and velocity carry over exactly). The same run without switching shows the coupled body's
    own energy error, about 0.25 % here."""
    totals, counts, pd_initial, pd_final = energy_history(True)
    first = next(k for k, c in enumerate(counts) if c > 0)
    before = totals[first - 1]
    drift = float(np.max(np.abs(totals[first:] / before - 1.0)))
    fixed, _, _, _ = energy_history(False)
    own = float(np.max(np.abs(fixed[first:] / fixed[first - 1] - 1.0)))
    print(
        f"\nswitching at constant energy: first switch by step {5 * (first + 1)}, {counts[-1]} nodes switched, "
        f"PD {100 * pd_initial:.1f} % -> {100 * pd_final:.1f} %, max |E / E_before - 1| = {100 * drift:.2f} % "
        f"(fixed partition: {100 * own:.2f} %)"
    )
    assert 5 <= first < 80, "the zone should start growing mid-run"
    assert counts[-1] >= 200
    assert drift < 0.01


def test_switching_is_identical_on_one_and_two_threads():
    raw = tomllib.loads((EX / "ha_bobaru_2010_model2.toml").read_text())
    raw["time"]["end"] = 30e-6
    results = []
    for threads in (1, 2):
        r = dict(raw, run={"threads": threads})
        engine, _, derived = build_engine(validate(r))
        engine.run(derived["steps"])
        results.append((engine.switch_counts(), engine.node_kind(), engine.damage(), engine.displacement()))
    (c1, k1, d1, u1), (c2, k2, d2, u2) = results
    assert c1 == c2 and c1[0] > 100
    assert np.array_equal(k1, k2)
    assert np.array_equal(d1, d2)
    assert np.array_equal(u1, u2)


def test_bad_switching_keys_name_the_key():
    base = tomllib.loads((EX / "ha_bobaru_2010_model2.toml").read_text())
    for patch, key in (
        ({"chi": 1.5}, "switching.chi"),
        ({"buffer": -1e-3}, "switching.buffer"),
        ({"measure": "strain"}, "switching.measure"),
        ({"speed": 1}, "switching.speed"),
    ):
        raw = dict(base, switching={**base["switching"], **patch})
        with pytest.raises(CaseError, match=key.replace(".", r"\.")):
            validate(raw)
    raw = dict(base, switching={**base["switching"], "buffer": 0.01})
    with pytest.raises(CaseError, match=r"switching\.buffer"):
        build_engine(validate(raw))
    raw = dict(base, model={"kind": "pd"})
    raw.pop("pd_zone")
    with pytest.raises(CaseError, match=r"switching\.enabled"):
        validate(raw)


@pytest.fixture(scope="module")
def seed_models(tmp_path_factory):
    """All-PD, Model II (chi = 0.6) and Model III (chi = 0.8) on the seed's 4242-node grid."""
    out = {}
    for name in ("pd4242", "model2", "model3"):
        raw = tomllib.loads((EX / f"ha_bobaru_2010_{name}.toml").read_text())
        raw.setdefault("output", {}).update(vtu=False, damage_png=False)
        d = tmp_path_factory.mktemp(name)
        out[name] = (peripoint.run(validate(raw), d, progress=False), d)
    return out


@pytest.mark.parametrize("model, target", [("model2", 0.294), ("model3", 0.2569)])
def test_adaptive_models_follow_the_crack_of_the_all_pd_run(seed_models, model, target):
    ref, _ = seed_models["pd4242"]
    s, out = seed_models[model]
    print(
        f"\n{model}: PD {100 * s['pd_fraction_initial']:.1f} % -> {100 * s['pd_fraction_final']:.1f} % "
        f"(seed {100 * target:.1f} %), branching x {s['branching_x_m'] * 1e3:.1f} mm at "
        f"{s['branching_time_s'] * 1e6:.1f} us (all-PD {ref['branching_x_m'] * 1e3:.1f} mm, "
        f"{ref['branching_time_s'] * 1e6:.1f} us), tips {np.round(np.array(s['tips_final']) * 1e3, 1).tolist()} "
        f"(all-PD {np.round(np.array(ref['tips_final']) * 1e3, 1).tolist()}), switches {s['switching']}"
    )
    assert abs(s["pd_fraction_initial"] - 0.09) < 0.01
    assert abs(s["pd_fraction_final"] - target) < 0.06
    assert abs(s["branching_x_m"] - ref["branching_x_m"]) <= 3e-3
    assert abs(s["branching_time_s"] - ref["branching_time_s"]) <= 3e-6
    tips, ref_tips = sorted(map(tuple, s["tips_final"])), sorted(map(tuple, ref["tips_final"]))
    assert len(tips) == len(ref_tips) == 2
    for a, b in zip(tips, ref_tips):
        assert np.hypot(a[0] - b[0], a[1] - b[1]) <= 3e-3
    # The crack never ran into an FPM node: no bond to an FPM node broke first.
    assert s["switching"]["late_switches"] == 0
    with open(out / "pd_fraction.csv") as f:
        rows = list(csv.DictReader(f))
    fractions = [float(r["pd_fraction"]) for r in rows]
    assert fractions[0] == pytest.approx(s["pd_fraction_initial"], abs=1e-6)
    assert fractions[-1] == pytest.approx(s["pd_fraction_final"], abs=1e-6)
    assert all(b >= a for a, b in itertools.pairwise(fractions)), "switching is one-way"
    assert json.loads((out / "summary.json").read_text())["switching"]["switched_nodes"] > 0


def test_a_bond_breaking_towards_an_fpm_node_switches_it_at_once(seed_models, tmp_path):
    """chi = 1: a pair reaches s0 in the same step as it breaks, so FPM ends of broken bonds
    switch late (SPEC 3.4). Every such switch is counted, the crack stays the all-PD one, and
    1 and 2 threads agree."""
    ref, _ = seed_models["pd4242"]
    runs = []
    for threads in (1, 2):
        raw = tomllib.loads((EX / "ha_bobaru_2010_model2.toml").read_text())
        raw["switching"]["chi"] = 1.0
        raw.setdefault("output", {}).update(vtu=False, damage_png=False)
        raw.setdefault("run", {})["threads"] = threads
        d = tmp_path / f"t{threads}"
        runs.append(peripoint.run(validate(raw), d, progress=False, quiet=True))
    late = [r["switching"]["late_switches"] for r in runs]
    assert late[0] > 0 and late[0] == late[1], late
    assert runs[0]["switching"] == runs[1]["switching"]
    assert runs[0]["tips_final"] == runs[1]["tips_final"]
    assert abs(runs[0]["branching_x_m"] - ref["branching_x_m"]) <= 3e-3


def test_a_restart_from_the_engine_state_continues_bit_for_bit():
    """state() after 400 steps, set_state() on a body rebuilt from the case, 520 more steps:
    the same bonds broken, the same nodes switched, the same fields as 920 steps straight."""
    case = validate(tomllib.loads((EX / "ha_bobaru_2010_model2.toml").read_text()))
    straight, _, _ = build_engine(case)
    straight.run(920)
    first, _, _ = build_engine(case)
    first.run(400)
    state = first.state()
    again, _, _ = build_engine(case)
    again.set_state(state)
    again.run(520)
    assert again.switch_counts() == straight.switch_counts() and straight.switch_counts()[0] > 100
    assert np.array_equal(again.node_kind(), straight.node_kind())
    assert np.array_equal(again.damage(), straight.damage())
    assert np.array_equal(again.displacement(), straight.displacement())
    assert np.array_equal(again.velocity(), straight.velocity())
    assert again.time == straight.time and again.external_work == straight.external_work
    # A state that does not fit the case is refused with the key named.
    other, _, _ = build_engine(validate(tomllib.loads((EX / "ha_bobaru_2010_coarse.toml").read_text())))
    with pytest.raises(peripoint.PeripointError, match="checkpoint"):
        other.set_state(state)
    broken = dict(state)
    del broken["velocity"]
    with pytest.raises(peripoint.PeripointError, match="velocity"):
        again.set_state(broken)


def test_loaded_boundary_nodes_switch_with_their_traction():
    """FPM on the outer node rows only, PD inside, chi = 0: the boundary nodes switch at once,
    their edge traction becomes the PD body force t/h, and the run is the all-PD run again
    (the same crack, the same work of the loads within 1 %). A restart through these switches
    continues bit for bit."""
    base = tomllib.loads((EX / "ha_bobaru_2010_model1.toml").read_text())
    raw = dict(
        base,
        pd_zone=[{"x": [0.0005, 0.0995], "y": [0.0005, 0.0395]}],
        switching={"enabled": True, "chi": 0.0},
    )
    case = validate(raw)
    ref_case = validate(tomllib.loads((EX / "ha_bobaru_2010_pd4242.toml").read_text()))
    engine, _, derived = build_engine(case)
    assert float((engine.node_kind() == 0).mean()) < 0.95
    engine.run(400)
    state = engine.state()
    engine.run(derived["steps"] - 400)
    assert (engine.node_kind() == 0).all()
    ref, _, _ = build_engine(ref_case)
    ref.run(derived["steps"])
    assert engine.external_work == pytest.approx(ref.external_work, rel=0.01)
    crack, ref_crack = engine.damage() > 0.35, ref.damage() > 0.35
    assert (crack != ref_crack).mean() < 0.01
    again, _, _ = build_engine(case)
    again.set_state(state)
    again.run(derived["steps"] - 400)
    assert np.array_equal(again.displacement(), engine.displacement())
    assert np.array_equal(again.damage(), engine.damage())


def test_boundary_nodes_switching_mid_run_keep_their_motion():
    """chi = 0.2 on the Model II case: the PD zone reaches the loaded edges within 200 steps,
    and their massless FPM nodes switch at steps inside a run call. Such a node moves on at the
    velocity of its last traction solve; the engine hands that velocity over when the node
    switches (it is not written every step), so 200 steps in one call must give the bits of
    20 calls of 10, whose ends write it anyway."""
    raw = tomllib.loads((EX / "ha_bobaru_2010_model2.toml").read_text())
    raw["switching"]["chi"] = 0.2
    case = validate(raw)
    stepwise, grid, _ = build_engine(case)
    y = grid.positions[:, 1]
    edge = (y == y.min()) | (y == y.max())
    stepwise.run(10)
    fpm_edge_at_10 = (stepwise.node_kind()[edge] == 1).sum()
    for _ in range(19):
        stepwise.run(10)
    switched_later = fpm_edge_at_10 - (stepwise.node_kind()[edge] == 1).sum()
    assert switched_later > 10
    straight, _, _ = build_engine(case)
    straight.run(200)
    assert np.array_equal(straight.node_kind(), stepwise.node_kind())
    assert np.array_equal(straight.velocity(), stepwise.velocity())
    assert np.array_equal(straight.displacement(), stepwise.displacement())
    assert straight.external_work == stepwise.external_work
