"""Hostile input: random and mutated case files either run or fail with the package's own error
type and a message naming the key. Never a Rust panic (it would surface as "internal engine
error"), never a Python exception from inside the engine or the setup (TypeError, KeyError,
OverflowError, numpy errors...)."""

from __future__ import annotations

import copy
import math
import re
import tempfile
import tomllib
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from peripoint import model, provenance  # noqa: E402
from peripoint.case import ARRAYS, SECTIONS, load_case, validate  # noqa: E402
from peripoint.errors import CaseError, PeripointError  # noqa: E402
from peripoint.runner import run, solve_static  # noqa: E402

# Small bodies (a few hundred nodes), so that an example takes milliseconds.
PD = {
    "case": {"name": "pd"},
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
    "discretization": {"spacing": 1e-3, "horizon": 3e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"start": [0.0, 0.005], "end": [0.01, 0.005]}],
    "traction": [{"edge": "top", "value": [0.0, 12e6]}, {"edge": "bottom", "value": [0.0, -12e6]}],
    "no_fail": [{"edge": "top"}, {"edge": "bottom"}],
    "time": {"dt": 5e-8, "steps": 3},
    "output": {"frames": 2, "vtu": False, "damage_png": False, "checkpoint_every": 2},
}
FPM = {
    "case": {"name": "fpm"},
    "model": {"kind": "fpm"},
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
    "discretization": {"nodes": [21, 11], "centring": "vertex"},
    "material": {"E": 65e9, "density": 2235.0},
    "fpm": {"cloud_size": 9},
    "traction": [{"edge": "top", "value": [0.0, 12e6], "amplitude": "ramp", "rise_time": 1e-6}],
    "time": {"end": 2e-7, "safety_factor": 0.8},
}
SWITCHING = {
    "case": {"name": "switching"},
    "model": {"kind": "coupled"},
    "geometry": {"x": [0.0, 0.03], "y": [0.0, 0.012]},
    "discretization": {"spacing": 1e-3, "horizon_factor": 3.0},
    "material": {"E": 65e9, "density": 2235.0, "s0": 0.002},
    "fpm": {"cloud_size": 9},
    "switching": {"enabled": True, "chi": 0.6},
    "output": {"checkpoint_every": 1},
    "pd_zone": [
        {"x": [0.008, 0.016], "y": [0.002, 0.01]},
        {"segment": [0.0, 0.006, 0.01, 0.006], "distance": 0.002},
    ],
    "notch": [{"start": [0.0, 0.006], "end": [0.012, 0.006]}],
    "traction": [{"edge": "top", "value": [0.0, 12e6]}, {"edge": "bottom", "value": [0.0, -12e6]}],
    "time": {"dt": 5e-8, "steps": 3},
}
COUPLED = {
    "case": {"name": "coupled"},
    "model": {"kind": "coupled"},
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01], "thickness": 2e-3},
    "discretization": {"spacing": 1e-3, "horizon": 3e-3, "centring": "vertex"},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "fpm": {"cloud_size": 13, "boundary": "fic"},
    "pd_zone": [{"polygon": [[0.005, 0.0], [0.015, 0.0], [0.015, 0.01], [0.005, 0.01]]}],
    "body_force": [{"x": [0.0, 0.004], "value": [1e9, 0.0], "amplitude": "ramp", "rise_time": 1e-6}],
    "constraint": [{"edge": "left", "component": "x", "velocity": 0.1}],
    "initial_velocity": [{"y": [0.0, 0.002], "value": [0.0, -1.0]}],
    "time": {"end": 1.5e-7, "damping": 1e3},
    "run": {"threads": 1, "breaking": False},
}
STATIC = {
    "case": {"name": "static"},
    "model": {"kind": "fpm"},
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.005]},
    "discretization": {"nodes": [17, 5], "centring": "vertex"},
    "material": {"E": 200e9, "nu": 0.3, "density": 7800.0, "plane": "strain"},
    "constraint": [{"edge": "left", "displacement": 0.0}],
    "traction": [{"edge": "right", "value": [0.0, -1e6]}],
    "run": {"kind": "static"},
}
PD_3D = {
    "case": {"name": "pd3d"},
    "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.006], "z": [0.0, 0.003]},
    "discretization": {"spacing": 1e-3, "horizon": 2.5e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"start": [0.0, 0.003], "end": [0.005, 0.003], "z": [0.0, 0.002]}],
    "traction": [{"edge": "top", "value": [0.0, 12e6, 0.0]}, {"edge": "front", "value": [0.0, 0.0, 1e6]}],
    "body_force": [{"x": [0.0, 0.002], "z": [0.0, 0.001], "value": [1e9, 0.0, 0.0]}],
    "constraint": [
        {"edge": "back", "component": "z", "displacement": 0.0},
        {"edge": "left", "velocity": 0.0},
    ],
    "initial_velocity": [{"y": [0.0, 0.001], "value": [0.0, -1.0, 0.0]}],
    "no_fail": [{"edge": "top"}, {"z": [0.0, 0.001], "x": [0.008, 0.01]}],
    "time": {"dt": 5e-8, "steps": 3},
    "output": {"frames": 2, "vtu": False, "damage_png": False, "checkpoint_every": 2},
}
# A body of another shape: a plate with a hole and a cut-out, a tab added, a polyline notch.
PD_SHAPE = {
    "case": {"name": "shape"},
    "geometry": {
        "x": [0.0, 0.02],
        "y": [0.0, 0.01],
        "cut": [
            {"centre": [0.014, 0.005], "radius": 0.002},
            {"polygon": [[0.0, 0.0], [0.004, 0.0], [0.0, 0.003]]},
        ],
        "add": [{"x": [0.008, 0.012], "y": [0.0095, 0.012]}],
    },
    "discretization": {"spacing": 1e-3, "horizon": 3e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"points": [[0.0, 0.006], [0.005, 0.006], [0.008, 0.0049]]}],
    "traction": [{"edge": "top", "value": [0.0, 12e6]}, {"edge": "bottom", "value": [0.0, -12e6]}],
    "time": {"dt": 5e-8, "steps": 3},
    "output": {"frames": 2, "vtu": True, "checkpoint_every": 2},
}
# A mesh body (tests/data/bar_quad.msh, by absolute path: no case file to be relative to), a
# traction on a boundary group and constraints and a no-fail region on groups.
PD_MESH = {
    "case": {"name": "mesh"},
    "geometry": {"mesh": str(Path(__file__).parent / "data" / "bar_quad.msh")},
    "discretization": {"horizon": 1.5e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"points": [[0.01, 0.0], [0.01, 0.002]]}],
    "traction": [{"group": "right", "value": [12e6, 0.0]}],
    "constraint": [{"group": "left", "displacement": 0.0, "component": "x"}],
    "no_fail": [{"group": "left"}],
    "time": {"dt": 5e-8, "steps": 3},
    "output": {"frames": 2, "vtu": True, "checkpoint_every": 2},
}
BASES = [PD, FPM, SWITCHING, COUPLED, STATIC, PD_3D, PD_SHAPE, PD_MESH]
for _base in BASES:  # pictures cost a quarter of a second each; a mutation may ask for them
    _base.setdefault("output", {}).update(damage_png=False)

NAMES = set(SECTIONS) | set(ARRAYS)
DOTTED = {f"{s}.{k}" for s, keys in SECTIONS.items() for k in keys} | {
    f"{s}[{i}].{k}" for s, keys in ARRAYS.items() for k in keys for i in range(4)
}
KEYS = {k for keys in (*SECTIONS.values(), *ARRAYS.values()) for k in keys}
START = re.compile(r"^(?:case file|([^\s:.\[]+)(?:\[\d+\])?(?:\.([^\s:]+))?):")


def names_a_key(msg: str, raw=None) -> bool:
    """The message starts with "section:", "section.key:", "array[k]:" or "array[k].key:" (of
    the schema, or an unknown key of the input), or names a dotted key or an array section of
    the schema."""
    m = START.match(msg)
    given = {f(p[-1]) for p in paths(raw) for f in (str, repr)} if isinstance(raw, dict) else set()
    if m and (m.group(1) is None or m.group(1) in NAMES | given) and (m.group(2) in {None} | given | KEYS):
        return True
    return any(k in msg for k in DOTTED) or any(f"({a})" in msg or f"[[{a}]]" in msg for a in ARRAYS)


def paths(d, prefix=()):
    """Every (container, key) path in a case dict: tables, array entries, list elements."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        out.append((*prefix, k))
        if isinstance(v, (dict, list)):
            out.extend(paths(v, (*prefix, k)))
    return out


def at(d, path):
    for p in path:
        d = d[p]
    return d


NUMBERS = st.one_of(
    st.sampled_from(
        [
            *(0, 1, 2, -1, 3, 7, 0.0, -0.0, -1.0, 0.5, 1e-300, 5e-324, 1e300, 1.7e308, -1.7e308),
            *(2**31, 2**63 - 1, -(2**63), math.nan, math.inf, -math.inf),
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
)
HOSTILE = st.one_of(
    NUMBERS,
    st.sampled_from(
        [
            *(True, False, "", "x", "top", "left", "pd", "fpm", "coupled", "static", "ramp", "vertex"),
            *("fic", "relative_displacement", "both", "../x", "a/b", "\x00", "é", [], [0], [1, 2, 3]),
            *([0.0, 0.0], [1.0, 0.0], [math.nan, 1.0], [0, 2**63 - 1], [[0, 0], [1, 1]], {}, {"a": 1}),
        ]
    ).map(copy.deepcopy),  # later mutations must not change the constants
    st.text(max_size=6),
    st.lists(st.floats(-0.05, 0.05), min_size=2, max_size=2),
)
# Scaling keeps most values plausible, so that many mutants get past the checks of the case
# file and reach the engine; the others probe the edges.
FACTORS = st.sampled_from([0, -1, 0.5, 0.9, 1.1, 2, 3, 10, 1e-3, 1e3, 1e6, 1e-9, 1 + 1e-12, 1 - 1e-12])
UNKNOWN_KEYS = ["bogus", "dt", "x", "Edge", "nodes", "kind", "line\nbreak"]
# (operation, weight)
OPS = ["scale"] * 8 + ["number"] * 4 + ["set"] * 2 + ["delete"] * 2 + ["entry"] * 2 + ["unknown", "section"]


def leaves(d, prefix=()):
    return [p for p in paths(d, prefix) if not isinstance(at(d, p), (dict, list)) or not at(d, p)]


@st.composite
def mutated_case(draw):
    raw = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 2, 3, 4]))):
        op = draw(st.sampled_from(OPS))
        if op == "section":
            name = draw(st.sampled_from([*sorted(NAMES), "bogus"]))
            raw[name] = draw(st.one_of(st.sampled_from([{}, [], [{}]]).map(copy.deepcopy), HOSTILE))
            continue
        ps = paths(raw) if op in ("entry", "unknown", "delete") and draw(st.booleans()) else leaves(raw)
        if not ps:
            break
        path = draw(st.sampled_from(ps))
        parent, key = at(raw, path[:-1]), path[-1]
        v = parent[key]
        if op == "delete":
            del parent[key]
        elif op == "set":
            parent[key] = draw(HOSTILE)
        elif op == "number":
            parent[key] = draw(NUMBERS)
        elif op == "scale":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                parent[key] = draw(HOSTILE)
            else:
                w = v * draw(FACTORS)
                parent[key] = int(w) if isinstance(v, int) and math.isfinite(w) and abs(w) < 2**63 else w
        elif op == "unknown":
            target = v if isinstance(v, dict) else parent
            if isinstance(target, dict):
                target[draw(st.sampled_from(UNKNOWN_KEYS))] = draw(HOSTILE)
        elif op == "entry":
            if isinstance(v, list) and v and isinstance(v[0], dict):
                v.append(copy.deepcopy(v[0]) if draw(st.booleans()) else {})
            elif isinstance(parent, list):
                parent.append(copy.deepcopy(v))
            else:
                parent[key] = [v, copy.deepcopy(v)]
    return raw


def attempt(raw) -> str:
    """Validate, build, run three steps (or solve), and write the resolved case; returns
    'ran' or the error message (checked to name a key)."""
    try:
        case = validate(raw)
        engine, grid, derived = model.build_engine(case)
        if case["run"]["kind"] == "static":
            solve_static(engine, grid.dim)
        else:
            engine.run(min(derived["steps"], 3))
            engine.damage(), engine.displacement(), engine.state()
        # The provenance file reads back, and the case in it validates to the same case.
        tomllib.loads(provenance.resolved_case_text(case, derived))
        assert validate(tomllib.loads(provenance.case_toml(case))).data == case.data
        if derived["steps"] <= 50:  # the whole run, with its output files
            with tempfile.TemporaryDirectory() as out:
                run(case, out, progress=False, quiet=True)
        return "ran"
    except PeripointError as e:  # CaseError and DivergenceError are PeripointErrors
        msg = str(e)
        assert "internal engine error" not in msg, f"engine panic: {msg}\ninput: {raw!r}"
        assert "\n" not in msg, msg
        assert names_a_key(msg, raw), f"message names no key: {msg!r}\ninput: {raw!r}"
        return msg


@pytest.fixture(autouse=True)
def small_memory_budget(monkeypatch):
    """Bodies above 200 MB are refused in this test (a mutated spacing asks for billions of
    nodes); the refusal itself is a CaseError naming the key."""
    monkeypatch.setattr(model, "memory_budget", lambda: 200 * 2**20)


def test_the_base_cases_run():
    for raw in BASES:
        assert attempt(copy.deepcopy(raw)) == "ran", raw["case"]["name"]


@settings(
    max_examples=300,
    derandomize=True,  # the same examples on every CI run
    deadline=None,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.function_scoped_fixture,
    ],
)
@given(mutated_case())
def test_mutated_cases_run_or_fail_with_a_message_naming_the_key(raw):
    outcome = attempt(raw)
    event("ran" if outcome == "ran" else "refused: " + outcome.split(":")[0].split("[")[0])


@settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(st.data())
def test_damaged_toml_text_is_a_case_error(tmp_path_factory, data):
    """Characters deleted, doubled or replaced in a case file's text: valid TOML runs like any
    case, invalid TOML is a CaseError naming the file."""
    text = provenance.case_toml(validate(copy.deepcopy(PD)))
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text) - 1))
        new = data.draw(
            st.sampled_from(["", "=", "[", "]", '"', "\n", "#", "x", "0", ".", "-", "e", text[i] * 2])
        )
        text = text[:i] + new + text[i + 1 :]
    path = tmp_path_factory.mktemp("toml") / "case.toml"
    path.write_text(text)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        with pytest.raises(CaseError, match="case file"):
            load_case(path)
        return
    attempt(raw)


SHAPED_FPM = {
    "model": {"kind": "fpm"},
    "run": {"kind": "static"},
    "discretization": {"spacing": 1e-3, "centring": "vertex"},
    "material": {"E": 65e9, "density": 2235.0},
    "constraint": [{"x": [0.0, 0.001], "component": "both", "displacement": 0.0}],
    "output": {"vtu": False},
}
HOSTILE_SHAPES = {
    # An arm 0.2 mm thick on a 1 mm grid holds one row of nodes: the clouds at its end are
    # collinear, so the quadratic fit has no y^2 term.
    "a sliver one node row thin": (
        {
            "x": [0.0, 0.01],
            "y": [0.0, 0.01],
            "add": [{"polygon": [[0.01, 0.0], [0.03, 0.0], [0.03, 0.0002], [0.01, 0.0002]]}],
        },
        r"^peripoint: error: fpm: the cloud of FPM node \d+ at \(\S+, 0\.0+e0\) m is ill-conditioned .*"
        r"refine discretization\.spacing, or use more nodes \(fpm\.cloud_size\)",
    ),
}


@pytest.mark.parametrize("what", HOSTILE_SHAPES)
def test_a_shape_fpm_cannot_model_is_one_line_naming_the_node(what, tmp_path):
    """Exit status 2 and one line on stderr naming the node (index and position) and the fix."""
    import subprocess
    import sys

    import tomli_w

    geometry, expected = HOSTILE_SHAPES[what]
    path = tmp_path / "case.toml"
    path.write_text(tomli_w.dumps({**SHAPED_FPM, "geometry": geometry}))
    r = subprocess.run(
        [sys.executable, "-m", "peripoint.cli", "run", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert re.match(expected, r.stderr), r.stderr
