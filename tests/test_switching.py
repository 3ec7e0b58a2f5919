"""Adaptive switching FPM -> PD (issue 5; Shojaei et al. 2016): the switching rule step by step against a
prediction from the displacements, the buffer, blocked triggers, energy through switches,
determinism, the case-file keys, the late-switch warning, and Models II and III of the seed
against the all-PD run on the 4242-node grid."""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import peripoint
from peripoint.case import validate
from peripoint.errors import CaseError
from peripoint.model import build_engine

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"

# The vibrating plate: 40 x 20 mm, dx = 0.5 mm, delta = 1.5 mm, the four edges held.
PLATE_X, PLATE_Y = 0.04, 0.02
BLOCK = {"x": [0.01525, 0.02475], "y": [0.00525, 0.01475]}  # the initial PD zone, 19 x 19 nodes


def vibrating_plate(
    threads=2, enabled=True, chi=0.3, steps=800, buffer=None, check_every=1, initial_velocity=()
):
    """40 x 20 mm plate (dx = 0.5 mm, delta = 1.5 mm), edges held, PD in a 19 x 19-node block at
    the centre, no breaking. Its standing wave strains the whole plate to chi s0, so the strain
    scan, which would switch most of it at once, is off: these tests are of the front."""
    switching = {"enabled": enabled, "chi": chi, "check_every": check_every, "scan_every": 0}
    if buffer is not None:
        switching["buffer"] = buffer
    return validate(
        {
            "case": {"name": "switch_energy"},
            "model": {"kind": "coupled"},
            "geometry": {"x": [0.0, PLATE_X], "y": [0.0, PLATE_Y]},
            "discretization": {"nodes": [81, 41], "centring": "vertex", "horizon": 1.5e-3},
            "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
            "pd_zone": [BLOCK],
            "switching": switching,
            "constraint": [{"edge": e, "displacement": 0.0} for e in ("top", "bottom", "left", "right")],
            "initial_velocity": list(initial_velocity),
            "time": {"steps": steps, "dt": 25e-9},
            "output": {"energy_every": 5, "vtu": False, "damage_png": False},
            "run": {"breaking": False, "threads": threads},
        }
    )


def standing_wave(x):
    """A standing wave whose strain peaks at the plate centre: v_x = 6 m/s sin(2 pi x / L) sin(pi y / H)."""
    v = np.zeros_like(x)
    v[:, 0] = 6.0 * np.sin(2 * np.pi * x[:, 0] / PLATE_X) * np.sin(np.pi * x[:, 1] / PLATE_Y)
    return v


def held_nodes(x):
    """The outer node rows, held in both components: FPM boundary nodes that may not switch."""
    return (
        (x[:, 0] == x[:, 0].min())
        | (x[:, 0] == x[:, 0].max())
        | (x[:, 1] == x[:, 1].min())
        | (x[:, 1] == x[:, 1].max())
    )


def family_pairs(x, derived):
    """The PD family as directed pairs (i, j): every node closer to i than delta + h/2, the
    partial-volume neighbours included (Seleson 2014, CMAME 282), as many as the engine's bonds."""
    radius = derived["horizon_m"] + 0.5 * derived["spacing_m"][0] * (1 - 1e-6)
    p = cKDTree(x).query_pairs(radius, output_type="ndarray")
    assert len(p) == derived["bonds"], "the family here is not the engine's"
    return np.r_[p[:, 0], p[:, 1]], np.r_[p[:, 1], p[:, 0]]


def trace_switches(case, steps, velocity=None, probe=None):
    """Run `case` (check_every = 1) one step at a time, and before looking at what the engine
    switched in a step, predict it from the documented rule (Shojaei et al.'s criterion on the
    bond stretch), from the node kinds before the step and the displacement the check sees (the
    forces' own, the one after the step):
    - the front: the switchable FPM nodes with a PD node in their family;
    - a front node with a pair at stretch >= chi s0 triggers; it and its FPM partners at
      >= chi s0 switch (the set T);
    - with them every switchable FPM node within `buffer` of a node of T (the buffer of T's
      nodes, not of the nodes the buffer itself adds);
    - a held FPM node that a triggered pair or the buffer of a T node names counts one blocked
      trigger each time.
    With `probe` (a body of the initial partition that never runs, so every switched node is an
    FPM node there), each step's switched nodes are weighed when they switch: kinetic energy,
    elastic energy by the FPM measure, and the jump of the measure to PD's at the same
    displacement. Total energy samples every 5 steps. Without bond breaking (no late switches)."""
    assert case["run"]["breaking"] is False
    engine, grid, derived = build_engine(case)
    x, n = grid.positions, len(grid.positions)
    if velocity is not None:
        engine.set_velocity(velocity)
    out = {
        "engine": engine,
        "grid": grid,
        "derived": derived,
        "start": engine.state(),
        "kinds0": engine.node_kind().copy(),
    }
    engine.take_energy_history()
    i, j = family_pairs(x, derived)
    xi = x[j] - x[i]
    length2 = (xi**2).sum(axis=1)
    limit = (1.0 + derived["switching_chi"] * derived["critical_stretch"]) ** 2  # on |xi + eta|^2 / |xi|^2
    near = length2 <= (derived["switching_buffer_m"] * (1 + 1e-9)) ** 2
    bi, bj = i[near], j[near]
    held = held_nodes(x)
    kinds = out["kinds0"].copy()
    mismatches, named, events, totals, counts = [], set(), [], [], []
    by_pairs = by_buffer = near_limit = left_in_buffer = 0
    front = None
    for _ in range(steps):
        if front is None:  # anew after each switch
            fpm = kinds == 1
            switchable = fpm & ~held
            next_to_pd = np.zeros(n, dtype=bool)
            next_to_pd[i[~fpm[j]]] = True
            front = switchable & next_to_pd
            out.setdefault("front0", front)
            on = front[i]
            fi, fj, fxi, fl2 = i[on], j[on], xi[on], length2[on]
        engine.run(1)
        u = engine.displacement()
        r2 = ((fxi + u[fj] - u[fi]) ** 2).sum(axis=1) / fl2
        near_limit += int((np.abs(r2 - limit) < 1e-9 * limit).sum())
        hot = r2 >= limit
        predicted = np.zeros(n, dtype=bool)
        if hot.any():
            predicted[fi[hot]] = True
            partner = hot & fpm[fj]
            predicted[fj[partner & switchable[fj]]] = True
            hit = fj[partner & ~switchable[fj]]
            by_pairs += len(hit)
            named.update(hit.tolist())
            around = predicted[bi] & fpm[bj]
            predicted[bj[around & switchable[bj]]] = True
            by_buffer += int((around & ~switchable[bj]).sum())
        now = engine.node_kind()
        switched = (kinds == 1) & (now == 0)
        if not np.array_equal(switched, predicted):
            mismatches.append((engine.step, int(switched.sum()), int(predicted.sum())))
        if switched.any():
            # FPM nodes left within `buffer` of a node switched in this step (by the buffer).
            left_in_buffer += int((switched[bi] & (now[bj] == 1) & ~held[bj]).sum())
            if probe is not None:
                new = np.flatnonzero(switched)
                vol = grid.volumes[new]
                w_fpm, w_pd = probe.strain_energy_density(u)[new], engine.strain_energy_density(u)[new]
                kinetic = (
                    0.5
                    * case["material"]["density"]
                    * (vol * (engine.velocity()[new] ** 2).sum(axis=1)).sum()
                )
                events.append((kinetic, (vol * w_fpm).sum(), abs((vol * (w_pd - w_fpm)).sum())))
            kinds = now.copy()
            front = None
        if engine.step % 5 == 0:
            h = engine.take_energy_history()
            assert h[:, 0].tolist() == [engine.step]
            totals.append(h[0, 2] + h[0, 3])
            counts.append(engine.switch_counts()[0])
    out.update(
        mismatches=mismatches,
        blocked_by_pairs=by_pairs,
        blocked_by_buffer=by_buffer,
        named_by_triggers=named,
        left_in_buffer=left_in_buffer,
        near_limit=near_limit,
        events=np.array(events).reshape(-1, 3),
        totals=np.array(totals),
        counts=counts,
        kinds=kinds,
    )
    return out


@pytest.fixture(scope="module")
def plate_traces():
    """The standing wave on the vibrating plate (chi = 0.3) traced step by step with no buffer,
    the default one (one spacing, 0.5 mm) and the largest (the horizon, 1.5 mm). One thread:
    a step per call; the results do not depend on the thread count (tested below)."""
    probe, grid, _ = build_engine(vibrating_plate(enabled=False, threads=1))
    v = standing_wave(grid.positions)
    out = {
        name: trace_switches(
            vibrating_plate(threads=1, buffer=b), 800, v, probe if name == "default" else None
        )
        for name, b in (("none", 0.0), ("default", None), ("horizon", 1.5e-3))
    }
    out["probe"] = probe
    return out


def fixed_partition_energy(engine, chunks=160, pairs=None):
    """Kinetic + elastic energy every 5 steps; with `pairs` (i, j, x_j - x_i, |x_j - x_i|^2),
    also the largest |xi + eta|^2 / |xi|^2 of each pair at those samples."""
    engine.take_energy_history()
    totals = []
    peak = None if pairs is None else np.zeros(len(pairs[0]))
    for _ in range(chunks):
        engine.run(5)
        h = engine.take_energy_history()
        totals.append(h[-1, 2] + h[-1, 3])
        if pairs is not None:
            i, j, xi, length2 = pairs
            u = engine.displacement()
            np.maximum(peak, ((xi + u[j] - u[i]) ** 2).sum(axis=1) / length2, out=peak)
    return np.array(totals), peak


def pd_over_fpm_stiffness(probe, x):
    """The generalised eigenvalues of the strain-energy density of a PD node (the block centre)
    against an FPM node (far from the block and the edges) over uniform strains: how far the PD
    measure of a strain's energy lies from the FPM one on this grid, the quadrature error of a
    delta = 3 dx family (Seleson 2014, CMAME 282)."""

    def form(node):
        basis = [
            np.array([[1.0, 0.0], [0.0, 0.0]]),
            np.array([[0.0, 0.0], [0.0, 1.0]]),
            np.array([[0.0, 0.5], [0.5, 0.0]]),
        ]

        def w(e):
            return probe.strain_energy_density(1e-3 * x @ e.T)[node]

        a = np.diag([2 * w(b) for b in basis])
        for p, q in itertools.combinations(range(3), 2):
            a[p, q] = a[q, p] = w(basis[p] + basis[q]) - (a[p, p] + a[q, q]) / 2
        return a

    kind = probe.node_kind()
    pd_node = np.argmin(np.hypot(x[:, 0] - PLATE_X / 2, x[:, 1] - PLATE_Y / 2))
    fpm_node = np.argmin(np.hypot(x[:, 0] - 0.0075, x[:, 1] - PLATE_Y / 2))
    assert kind[pd_node] == 0 and kind[fpm_node] == 1
    return np.sort(np.linalg.eigvals(np.linalg.solve(form(fpm_node), form(pd_node))).real)


def test_switching_mid_run_keeps_the_total_energy(plate_traces):
    """The PD zone grows from 11 % to 23 % while the plate vibrates (no bonds break;
    displacement and velocity carry over). A switch changes the energy only through the
    measure: its nodes' strain energy is counted by their bonds from then on instead of their
    FPM rows, two discretisations that differ by a few per cent at the same displacement. So
    kinetic + elastic energy stays, after the first switch, within the fixed partition's own
    energy error (the coupled scheme's, 0.35 % here) plus those jumps plus the spread of that
    error between the initial and the final partition."""
    t = plate_traces["default"]
    engine, grid, derived = t["engine"], t["grid"], t["derived"]
    x, n = grid.positions, len(grid.positions)
    totals, counts, front = t["totals"], t["counts"], t["front0"]
    first = next(k for k, c in enumerate(counts) if c > 0)
    before = totals[first - 1]
    drift = float(np.max(np.abs(totals[first:] / before - 1.0)))
    # The initial partition without switching, with the peak stretch of the initial front's
    # pairs (every 5 steps).
    fixed, _, _ = build_engine(vibrating_plate(enabled=False, threads=1))
    fixed.set_velocity(standing_wave(x))
    i, j = family_pairs(x, derived)
    i, j = i[front[i]], j[front[i]]
    xi = x[j] - x[i]
    initial, peak = fixed_partition_energy(fixed, pairs=(i, j, xi, (xi**2).sum(axis=1)))
    tripped = np.zeros(n, dtype=bool)
    tripped[i[peak >= (1.0 + derived["switching_chi"] * derived["critical_stretch"]) ** 2]] = True
    tripped &= front
    # The final partition without switching: the end state's kinds and bonds given to the start
    # state of a body that never checks.
    frozen, _, _ = build_engine(vibrating_plate(threads=1, check_every=10**9))
    end = engine.state()
    frozen.set_state({**t["start"], **{k: end[k] for k in ("pd_node", "bond_weight", "bond_break_length2")}})
    assert np.array_equal(frozen.node_kind(), engine.node_kind())
    final, _ = fixed_partition_energy(frozen)
    assert frozen.switch_counts() == (0, 0, 0)
    own = float(np.max(np.abs(initial[first:] / initial[first - 1] - 1.0)))
    spread = float(np.max(np.abs(initial[first:] - final[first:])) / before)
    kinetic, elastic, jump = t["events"].sum(axis=0)
    lo, hi = pd_over_fpm_stiffness(plate_traces["probe"], x)[[0, -1]]
    margin = jump / before + spread
    pd_initial, pd_final = float((t["kinds0"] == 0).mean()), float((engine.node_kind() == 0).mean())
    print(
        f"\nswitching at constant energy: first switch by step {5 * (first + 1)}, {counts[-1]} nodes switched; "
        f"initial front {front.sum()} nodes, {tripped.sum()} of them with a pair at chi s0 in the fixed partition; "
        f"PD {100 * pd_initial:.1f} % -> {100 * pd_final:.1f} %; max |E / E_before - 1| = {100 * drift:.3f} %, "
        f"fixed partition {100 * own:.3f} %, spread to the final partition {100 * spread:.3f} %; the switched nodes "
        f"carried KE {100 * kinetic / before:.2f} % and strain energy {100 * elastic / before:.2f} % of E; measure "
        f"jumps {100 * jump / before:.3f} % of E = {100 * jump / elastic:.2f} % of their strain energy (PD / FPM "
        f"stiffness {lo:.4f} .. {hi:.4f})"
    )
    assert 5 <= first < 80, "the zone should start growing mid-run"
    # How far it grows. Until the first switch this run is the fixed partition's, whose
    # standing wave strains a pair of 248 of the 252 initial front nodes (every FPM node with a
    # PD node in its family) to chi s0: those switch, and the zone grows by at least that much
    # (measured: 396 nodes, 10.9 % -> 22.8 %; the block is 19 x 19 nodes). No trigger named a
    # held edge node.
    assert t["kinds0"].tolist().count(0) == 19 * 19
    assert tripped.sum() > 0.9 * front.sum()
    assert (engine.node_kind()[tripped] == 0).all()
    assert pd_final - pd_initial >= tripped.sum() / n
    assert engine.switch_counts()[2] == 0
    # The measure jumps: at most the PD / FPM stiffness mismatch of uniform strains (the extreme
    # generalised eigenvalue, 1.058: 5.8 %) times the switched nodes' strain energy; measured
    # 3.45 % of it. A switched node whose bonds started at zero or double weight would jump by
    # about 100 % of its strain energy.
    assert jump <= max(1 - lo, hi - 1) * elastic
    # The energy: own error + jumps + spread (0.347 + 0.327 + 0.094 = 0.768 %; measured drift
    # 0.718 %).
    assert drift <= own + margin
    # A switch that dropped its nodes' velocity would change E by their kinetic energy (5.8 %
    # of E), one that dropped their displacement by about their strain energy (9.5 %): each
    # more than ten times the margin (0.42 %).
    assert min(kinetic, elastic) >= 10 * margin * before


@pytest.mark.parametrize("name", ["none", "default", "horizon"])
def test_each_switch_is_the_trigger_pairs_and_their_buffer(plate_traces, name):
    """At every step (the check interval), the nodes the engine switched are exactly those the
    rule predicts from the displacement (`trace_switches`): the front nodes with a pair at chi s0,
    their partners at chi s0, and every switchable FPM node within `buffer` of those, distances
    from grid.positions. No pair came within 1e-9 of the threshold, so the prediction is
    unambiguous. The nodes the buffer adds bring no buffer of their own (else the zone would
    sweep the plate in one step): with a buffer, FPM nodes stay within it of some nodes
    switched in a step, the ones the buffer added."""
    t = plate_traces[name]
    assert t["derived"]["switching_buffer_m"] == {"none": 0.0, "default": 0.5e-3, "horizon": 1.5e-3}[name]
    assert t["near_limit"] == 0
    assert t["mismatches"] == []
    switched = t["engine"].switch_counts()[0]
    assert switched == int(((t["kinds0"] == 1) & (t["kinds"] == 0)).sum()) > 0
    assert t["blocked_by_pairs"] + t["blocked_by_buffer"] == t["engine"].switch_counts()[2] == 0
    assert (t["left_in_buffer"] > 0) == (name != "none")


def test_a_wider_buffer_switches_more_nodes(plate_traces):
    """The same loading with buffer 0, one spacing and the horizon: 346, 396 and 536 nodes."""
    counts = [plate_traces[name]["engine"].switch_counts()[0] for name in ("none", "default", "horizon")]
    print(f"\nswitched nodes with buffer 0, 0.5 mm, 1.5 mm: {counts}")
    assert counts[0] < counts[1] < counts[2]


def test_held_boundary_nodes_block_their_triggers(tmp_path):
    """The PD block pushed upwards at 6 m/s (chi = 0.4, 400 steps): the zone reaches the held top
    and bottom edges, whose nodes keep their FPM rows. Every trigger that named one is counted:
    the engine's count is the rule's (the triggered pairs and the buffer namings found from the
    displacements, 40 + 27 = 67 here), at least one per held node a triggered pair named (26),
    the summary's blocked_triggers on two threads is the same, and every held node stays FPM."""
    iv = [{**BLOCK, "value": [0.0, 6.0]}]
    t = trace_switches(vibrating_plate(threads=1, chi=0.4, steps=400, initial_velocity=iv), 400)
    engine, x = t["engine"], t["grid"].positions
    held = held_nodes(x)
    blocked = engine.switch_counts()[2]
    print(
        f"\nblocked triggers: {blocked} (predicted {t['blocked_by_pairs']} by triggered pairs + "
        f"{t['blocked_by_buffer']} by the buffer), held nodes named by a triggered pair "
        f"{len(t['named_by_triggers'])}, switched {engine.switch_counts()[0]}"
    )
    assert t["near_limit"] == 0 and t["mismatches"] == []
    assert blocked == t["blocked_by_pairs"] + t["blocked_by_buffer"]
    named = np.array(sorted(t["named_by_triggers"]))
    assert len(named) > 0 and blocked >= len(named)
    assert held[named].all()
    kinds = engine.node_kind()
    assert (kinds[held] == 1).all()
    peripoint.run(
        vibrating_plate(threads=2, chi=0.4, steps=400, initial_velocity=iv), tmp_path, progress=False
    )
    assert json.loads((tmp_path / "summary.json").read_text())["switching"] == {
        "enabled": True,
        "switched_nodes": engine.switch_counts()[0],
        "late_switches": 0,
        "blocked_triggers": blocked,
    }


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


def run_capturing_stderr(case, out, **kw):
    """peripoint.run, and what it wrote on stderr (the late-switch warning): sys.stderr swapped
    for the run, as capsys does, so that module fixtures can share the runs."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        summary = peripoint.run(case, out, progress=False, **kw)
    return summary, err.getvalue()


@pytest.fixture(scope="module")
def seed_models(tmp_path_factory):
    """All-PD, Model II (chi = 0.6) and Model III (chi = 0.8) on the seed's 4242-node grid,
    all-PD under a load 3 % higher and 3 % lower, and Model II with chi = 1 on one thread
    (warnings on) and on two (quiet=True): name -> (summary, stderr, output folder)."""
    out = {}
    for name, example, chi, threads, quiet in (
        ("pd4242", "pd4242", None, None, False),
        ("pd4242_load+3%", "pd4242", None, None, False),
        ("pd4242_load-3%", "pd4242", None, None, False),
        ("model2", "model2", None, None, False),
        ("model3", "model3", None, None, False),
        ("chi1", "model2", 1.0, 1, False),
        ("chi1_quiet", "model2", 1.0, 2, True),
    ):
        raw = tomllib.loads((EX / f"ha_bobaru_2010_{example}.toml").read_text())
        raw.setdefault("output", {}).update(vtu=False, damage_png=False)
        if chi is not None:
            raw["switching"]["chi"] = chi
        if threads is not None:
            raw.setdefault("run", {})["threads"] = threads
        if name.startswith("pd4242_load"):
            for t in raw["traction"]:
                t["value"] = [v * (1.03 if "+" in name else 0.97) for v in t["value"]]
        d = tmp_path_factory.mktemp(name.replace("%", ""))
        out[name] = (*run_capturing_stderr(validate(raw), d, quiet=quiet), d)
    return out


# The claim: on the 4242-node grid the adaptive models branch where all-PD does, within one
# grid spacing and 1 us. The spacing is dx = 1 mm (dy = 40/41 mm is finer); branching figures
# are node positions and sample times, so 1e-9 m and 1e-12 s only absorb float noise.
SPACING = 1e-3
ONE_US = 1e-6


def missed(reason):
    return pytest.mark.xfail(strict=True, reason=reason)


def crack_figures(s):
    return (
        f"branching x {s['branching_x_m'] * 1e3:.1f} mm at {s['branching_time_s'] * 1e6:.1f} us, "
        f"tips {np.round(np.array(s['tips_final']) * 1e3, 1).tolist()}, PD {100 * s['pd_fraction_initial']:.1f} % -> "
        f"{100 * s['pd_fraction_final']:.1f} %, switches {s.get('switching')}"
    )


def tip_distance(a, b):
    """The larger of the two distances between the final tips of two runs, paired by order."""
    ta, tb = sorted(map(tuple, a["tips_final"])), sorted(map(tuple, b["tips_final"]))
    assert len(ta) == len(tb) == 2
    return max(math.dist(p, q) for p, q in zip(ta, tb))


@pytest.mark.parametrize("model", ["model2", "model3"])
def test_adaptive_models_follow_the_crack_of_the_all_pd_run(seed_models, model):
    """Branching within one spacing of the all-PD branching point and within 1 us of its time
    (measured: all-PD 70.0 mm at 27.0 us; Model II 71.0 mm at 27.0 us; Model III 70.0 mm at
    26.0 us)."""
    ref, s = seed_models["pd4242"][0], seed_models[model][0]
    print(f"\nall-PD: {crack_figures(ref)}\n{model}: {crack_figures(s)}")
    assert abs(s["branching_x_m"] - ref["branching_x_m"]) <= SPACING + 1e-9
    assert abs(s["branching_time_s"] - ref["branching_time_s"]) <= ONE_US + 1e-12


@pytest.mark.parametrize("model", ["model2", "model3", "chi1"])
def test_adaptive_models_end_at_the_all_pd_tips(seed_models, model):
    """The final tips, 19 us of branch growth after branching, within what the all-PD run itself
    moves them under a change of the size the coupling makes. The FPM zone has the continuum
    stiffness and the PD zone the PD one, 3.3 % above it in uniaxial strain for a 3-spacing
    horizon; all-PD under a load 3 % higher or lower (the same strains as a 3 % softer or stiffer
    body) ends its tips up to 2 mm away (measured; 1.4 mm for 1 %, 1 mm already for 0.1 %).
    The tolerance is that envelope, computed here, plus one spacing for the node positions the
    tips are (measured: Model II 2.2 mm, Model III 1.0 mm, chi = 1 2.8 mm)."""
    ref, s = seed_models["pd4242"][0], seed_models[model][0]
    envelope = max(tip_distance(ref, seed_models[k][0]) for k in ("pd4242_load+3%", "pd4242_load-3%"))
    d = tip_distance(ref, s)
    print(f"\n{model}: tips {d * 1e3:.1f} mm from all-PD; all-PD under +-3 % load: {envelope * 1e3:.1f} mm")
    assert SPACING <= envelope <= 3 * SPACING  # the sensitivity the tolerance rests on
    assert d <= envelope + SPACING + 1e-9


@pytest.mark.parametrize(
    "model, seed",
    [
        pytest.param(
            "model2", 0.294, marks=missed("Model II ends at 23.8 % PD, 5.6 points below the seed's 29.4 %")
        ),
        ("model3", 0.2569),
    ],
)
def test_adaptive_models_end_at_the_seeds_pd_fraction(seed_models, model, seed):
    """The PD fraction at 46 us within 5 points of the seed talk's (Shojaei et al.: 29.4 % for
    Model II, 25.69 % for Model III; measured 23.8 % and 21.2 %)."""
    s = seed_models[model][0]
    assert abs(s["pd_fraction_final"] - seed) <= 0.05


@pytest.mark.parametrize("model", ["model2", "model3"])
def test_adaptive_models_switch_ahead_of_the_crack(seed_models, model):
    """PD starts on the 19 x 20-node block (380 of 4242 nodes); the crack never runs into an FPM
    node (no bond to one broke first, so no warning); no trigger is blocked (every boundary node
    of these plates is free or loaded, so it may switch); the PD fraction in pd_fraction.csv
    only grows and ends at the summary's."""
    s, err, out = seed_models[model]
    assert s["pd_fraction_initial"] == pytest.approx(380 / 4242, abs=1e-12)
    assert s["switching"]["late_switches"] == 0
    assert err == ""
    assert s["switching"]["blocked_triggers"] == 0
    with open(out / "pd_fraction.csv") as f:
        rows = list(csv.DictReader(f))
    fractions = [float(r["pd_fraction"]) for r in rows]
    assert fractions[0] == pytest.approx(s["pd_fraction_initial"], abs=1e-6)
    assert fractions[-1] == pytest.approx(s["pd_fraction_final"], abs=1e-6)
    assert all(b >= a for a, b in itertools.pairwise(fractions)), "switching is one-way"
    summary = json.loads((out / "summary.json").read_text())["switching"]
    assert summary == s["switching"]
    assert summary["switched_nodes"] == round((s["pd_fraction_final"] - s["pd_fraction_initial"]) * 4242) > 0


def test_a_bond_breaking_towards_an_fpm_node_switches_it_at_once(seed_models):
    """chi = 1: a pair reaches s0 in the same step as it breaks, so FPM ends of broken bonds
    switch late (the pair is at s0 already; it switches all the same). Every such switch is
    counted, the run warns once on stderr with the count (nothing with quiet=True), the crack
    branches at the all-PD point, and 1 and 2 threads agree."""
    ref = seed_models["pd4242"][0]
    (one, err, _), (two, quiet_err, _) = seed_models["chi1"], seed_models["chi1_quiet"]
    late = one["switching"]["late_switches"]
    print(f"\nchi = 1: {crack_figures(one)}\nstderr: {err!r}")
    assert late > 0 and two["switching"]["late_switches"] == late
    assert one["switching"] == two["switching"]
    assert one["tips_final"] == two["tips_final"]
    warning = rf"warning: {late} node\(s\) switched only after a bond to them broke; switching\.chi = 1\.0 is too high "
    lines = err.splitlines()
    assert len(lines) == 1 and re.match(warning, lines[0]), err
    assert quiet_err == ""
    assert abs(one["branching_x_m"] - ref["branching_x_m"]) <= SPACING + 1e-9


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


def _plate_3d(kind: str, surface_correction: str = "energy") -> dict:
    """A 3D plate 24 x 16 x 2 mm (48 x 32 x 4 nodes, dx = 0.5 mm, delta = 1.5 mm), a
    through-thickness notch to (5, 8) mm, 12 MPa on top and bottom (those rows unbreakable);
    coupled: adaptive switching (chi = 0.6) from a 2 x 2 mm PD block at the notch tip."""
    return validate(
        {
            "model": {"kind": kind},
            "geometry": {"x": [0.0, 0.024], "y": [0.0, 0.016], "z": [0.0, 0.002]},
            "discretization": {
                "spacing": 0.5e-3,
                "horizon": 1.5e-3,
                "surface_correction": surface_correction,
            },
            "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
            "notch": [{"start": [0.0, 0.008], "end": [0.005, 0.008]}],
            **({"pd_zone": [{"x": [0.0045, 0.0065], "y": [0.007, 0.009]}]} if kind == "coupled" else {}),
            "traction": [
                {"edge": "top", "value": [0.0, 12e6, 0.0]},
                {"edge": "bottom", "value": [0.0, -12e6, 0.0]},
            ],
            "no_fail": [{"edge": "top"}, {"edge": "bottom"}],
            "switching": {"enabled": kind == "coupled", "chi": 0.6},
            "time": {"dt": 2.5e-8, "steps": 800},
        }
    )


def _tip_track_3d(kind: str) -> tuple[list, int, int]:
    """The crack tip (x, y) [m] every 50 steps over 800 (None before the crack starts), the PD
    nodes at the end and the node count."""
    from peripoint import crack

    engine, grid, _ = build_engine(_plate_3d(kind))
    track = []
    for _ in range(16):
        engine.run(50)
        damage = grid.through_thickness(engine.damage())
        state = crack.analyse(grid.plane_positions, damage, 0.35, 0.5e-3, [(0.0, 0.008, 0.005, 0.008)], 3e-3)
        track.append(state.tips[0] if len(state.tips) == 1 else None)
    return track, int((engine.node_kind() == 0).sum()), grid.nodes


def test_3d_adaptive_switching_follows_the_all_pd_crack():
    """Adaptive switching in 3D: the crack of the coupled plate (`_plate_3d`) runs where the
    all-PD plate's runs. Both with the surface correction, which makes the PD part of a plate 4
    nodes thick as stiff as its FPM part (theory.md). The crack runs straight along the notch
    line, about 1.5 mm per sample (1,200 m/s); from the first sample where both have started,
    the two tips stay within two spacings (1 mm) of each other, less than one sample's advance
    of the crack, i.e. the adaptive crack runs at the all-PD time within 0.8 us. Measured: all-PD
    7.25 -> 20.25 mm from step 300, adaptive 5.75 (step 250) -> 20.75 mm, at most 0.5 mm apart;
    the PD zone grows from 1 % to about a fifth of the nodes, along the crack."""
    pd, _, _ = _tip_track_3d("pd")
    adaptive, pd_nodes, nodes = _tip_track_3d("coupled")
    print(f"\nall-PD tips: {pd}\nadaptive tips: {adaptive}\nPD nodes at the end: {pd_nodes} of {nodes}")
    both = [(a, b) for a, b in zip(pd, adaptive) if a is not None and b is not None]
    assert len(both) >= 8
    for a, b in both:
        assert abs(a[1] - 0.008) <= 0.25e-3 + 1e-9 and abs(b[1] - 0.008) <= 0.25e-3 + 1e-9
        assert abs(a[0] - b[0]) <= 1e-3 + 1e-9, (a, b)
    assert 0.1 * nodes < pd_nodes < 0.4 * nodes
