"""The command line fuzzed: `peripoint run` on mutated case files, on `--set` overrides and on
case files that are not UTF-8 text.

test_hostile_input fuzzes `validate` and the engine setup from Python; this file drives the
layer a user meets, `peripoint.cli.main`, in process: the file read from disk and decoded, the
overrides parsed and applied, the run and its output files, the exit status and what lands on
stderr. Every outcome is either exit status 0 (a valid mutant ran, and wrote its summary) or
exit status 2 with exactly one line on stderr, no traceback, and that line naming the key that
was mutated. Where a mutation is wrong on its face (a wrong type, an unknown key, a missing
required key) the line must start with that very key; other mutations (a scaled spacing, say)
may surface under a neighbouring key, and there any key of the case will do.

The examples are derandomised, and the cases a user is likely to hit are pinned with their
exact outcome, so that CI sees the same inputs on every run."""

from __future__ import annotations

import contextlib
import copy
import json
import math
import re
import tempfile
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from unittest import mock

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

# The same small bodies, value pools and key check as the in-process fuzzer; the memory budget
# fixture (autouse) is imported so that it applies here too: a mutated spacing may ask for
# billions of nodes, which must be refused, not allocated.
from test_hostile_input import (  # noqa: E402
    BASES as HOSTILE_BASES,
)
from test_hostile_input import (  # noqa: E402
    FACTORS,
    HOSTILE,
    UNKNOWN_KEYS,
    mutated_case,
    names_a_key,
    paths,
    small_memory_budget,  # noqa: F401
)

from peripoint import model, provenance  # noqa: E402
from peripoint.case import ARRAYS, REQUIRED, SECTIONS  # noqa: E402
from peripoint.cli import main  # noqa: E402


def _small(raw: dict) -> dict:
    # No VTU series and no pictures: a valid mutant then runs in tens of milliseconds.
    raw = copy.deepcopy(raw)
    raw.setdefault("output", {}).update(vtu=False, damage_png=False)
    return raw


BASES = {raw["case"]["name"]: _small(raw) for raw in HOSTILE_BASES}
PD_DT = BASES["pd"]["time"]["dt"]
DELETE = "<delete>"  # an edit that removes the key
ERROR = "peripoint: error: "
# Generated mutants may ask for millions of steps (time.steps x 1e6 of a body that checkpoints
# every step); past this many they are refused as runs past the real limit are. The pinned
# examples run under the real limit.
STEP_CAP = 1000
SETTINGS = dict(
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@dataclass(frozen=True)
class Mutant:
    """One command line: a base case, edits of its table or raw bytes for the whole file, and
    --set arguments; what the outcome must be."""

    base: str = "pd"
    edits: tuple = ()  # ((path, value), ...): path a tuple of keys and indices; DELETE removes
    sets: tuple = ()  # "key=value" strings for --set
    data: bytes | None = None  # the file's bytes, in place of the base's TOML
    table: dict | None = None  # the case as a table, in place of the base with its edits
    names: frozenset | None = None  # keys one of which the error line must start with
    hints: frozenset = frozenset()  # without names: keys it may start with, besides any of the case
    fails: bool = False  # exit status 2 is required (not only allowed)
    exit: int | None = None  # pinned examples: the exit status ...
    says: str | None = None  # ... and a regular expression the error line must match ("{path}": the file)


def mutated(m: Mutant) -> dict:
    raw = copy.deepcopy(BASES[m.base])
    for path, value in m.edits:
        d = raw
        for p in path[:-1]:
            d = d.setdefault(p, {}) if isinstance(d, dict) else d[p]
        if value == DELETE:
            del d[path[-1]]
        else:
            d[path[-1]] = copy.deepcopy(value)
    return raw


def shown(key) -> str:
    """A key as the messages show it: its repr when empty or holding a line break."""
    key = str(key)
    return key if key and key.isprintable() else repr(key)


def drive(m: Mutant, capfd) -> tuple[int, str, dict | None]:
    """Run `peripoint run` on the mutant in a fresh folder; check the outcome and return the exit
    status, the error message ("" after a run) and the run's summary.json (None after an error)."""
    with tempfile.TemporaryDirectory() as tmp:
        case = Path(tmp) / "case.toml"
        raw = None
        if m.data is not None:
            case.write_bytes(m.data)
        else:
            raw = m.table if m.table is not None else mutated(m)
            case.write_text(provenance.dumps_toml(raw), encoding="utf-8")
        out = Path(tmp) / "out"
        argv = ["run", str(case), "--out", str(out), "--no-progress", "--quiet"]
        # --set=VALUE: a value starting with "-" is then no option to argparse.
        argv += [f"--set={s}" for s in m.sets]
        capfd.readouterr()
        cap = mock.patch.object(model, "MAX_STEPS", STEP_CAP) if m.exit is None else contextlib.nullcontext()
        try:
            with cap:
                code = main(argv)
        except SystemExit as e:  # argparse refuses the command line itself
            code = e.code
        # Any other exception escapes here, and is the traceback a user would see. capfd (not
        # capsys): what the engine writes to the file descriptors directly counts too.
        got = capfd.readouterr()
        assert "Traceback" not in got.err, got.err
        if code == 0:
            assert got.err == "" and got.out == "", got  # --quiet: nothing but errors
            summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
            assert summary["status"] == "complete", summary
            msg = ""
        else:
            summary = None
            assert code == 2, f"exit status {code}: {got.err}"  # 74 is for a disk that fails
            assert got.err.endswith("\n") and got.err.count("\n") == 1, got.err
            assert got.err.startswith(ERROR), got.err
            msg = got.err[len(ERROR) : -1]
            assert "internal engine error" not in msg, msg
            if m.names is not None:
                assert any(msg.startswith(k + ":") for k in m.names), (msg, sorted(m.names))
            else:
                hinted = any(msg.startswith(k + ":") for k in m.hints)
                assert hinted or names_a_key(msg, raw), (msg, sorted(m.hints))
        if m.fails:
            assert code == 2, f"a run where an error naming {sorted(m.names or ())} was due"
        if m.exit is not None:
            assert code == m.exit, (code, msg)
        if m.says is not None:
            assert re.search(m.says.replace("{path}", re.escape(str(case))), msg), msg
        return code, msg, summary


# --- what a key accepts, independently of the validator ----------------------------------------
def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def wrong_type(kind, v) -> bool:
    """The value cannot be of the schema kind at all (a string for a number, a table for a
    pair, nan for a finite number, a word not among the choices)."""
    if isinstance(kind, tuple):
        return v not in kind or not isinstance(v, str)
    if kind == "float":
        return not (_num(v) and math.isfinite(v))
    if kind == "int":
        return not isinstance(v, int) or isinstance(v, bool)
    if kind == "bool":
        return not isinstance(v, bool)
    if kind == "str":
        return not isinstance(v, str)
    size = {"vec4": 4}.get(kind, 2)
    if kind in ("polygon", "polyline", "polygon3d"):
        width = 3 if kind == "polygon3d" else 2
        return not (
            isinstance(v, list)
            and len(v) >= (2 if kind == "polyline" else 3)
            and all(isinstance(p, list) and len(p) == width and not wrong_type("vector", p) for p in v)
        )
    if kind == "polygons":
        return not (isinstance(v, list) and not any(wrong_type("polygon", p) for p in v))
    if kind == "shapes":  # [[geometry.add]] entries: one table or a list of them
        return not (isinstance(v, dict) or (isinstance(v, list) and all(isinstance(e, dict) for e in v)))
    whole = kind == "counts"
    sizes = (2, 3) if kind in ("counts", "vector") else (size,)
    return not (
        isinstance(v, list)
        and len(v) in sizes
        and all((isinstance(x, int) and not isinstance(x, bool)) if whole else _num(x) for x in v)
        and all(math.isfinite(x) for x in v)
    )


def display(path) -> str:
    """The key as the messages write it: "time.dt", "notch[0].start", "time.'line\\nbreak'"."""
    if path[0] in ARRAYS and len(path) > 1 and str(path[1]).isdigit():
        return f"{path[0]}[{path[1]}]" + "".join(f".{shown(p)}" for p in path[2:])
    return ".".join(shown(p) for p in path)


def schema_slots(raw: dict) -> list[tuple[tuple, object]]:
    """(path, kind) of every key the schema allows in this case: all keys of every section, and
    all keys of each existing [[array]] entry."""
    out = [((sec, k), spec[0]) for sec, keys in SECTIONS.items() for k, spec in keys.items()]
    for arr, keys in ARRAYS.items():
        for i, _ in enumerate(raw.get(arr, [])):
            out += [((arr, i, k), spec[0]) for k, spec in keys.items()]
    return out


def schema_of(path) -> tuple[dict, bool] | None:
    """The schema of the table at `path` and whether it is an [[array]] entry (None: no table)."""
    if len(path) == 1 and path[0] in SECTIONS:
        return SECTIONS[path[0]], False
    if len(path) == 2 and path[0] in ARRAYS and isinstance(path[1], int):
        return ARRAYS[path[0]], True
    return None


def required_sections(raw: dict) -> set[str]:
    static = raw.get("run", {}).get("kind") == "static"
    return {"geometry", "discretization", "material"} | (set() if static else {"time"})


# --- mutations of the case file ------------------------------------------------------------------
NAMES = sorted(set(SECTIONS) | set(ARRAYS))
# Weights: a type error per key, a scaled number, a deleted key, an unknown key, a section
# replaced, an unknown section.
FILE_OPS = ["set"] * 4 + ["scale"] * 3 + ["delete"] * 2 + ["unknown", "section", "bogus"]


@st.composite
def file_mutants(draw) -> Mutant:
    base = draw(st.sampled_from(sorted(BASES)))
    raw = BASES[base]
    op = draw(st.sampled_from(FILE_OPS))
    if op == "set":
        path, kind = draw(st.sampled_from(schema_slots(raw)))
        value = draw(HOSTILE)
        bad = wrong_type(kind, value)
        return Mutant(base, ((path, value),), names=frozenset([display(path)]) if bad else None, fails=bad)
    if op == "scale":
        numbers = [p for p in paths(raw) if _num(_at(raw, p))]
        path = draw(st.sampled_from(numbers))
        v, f = _at(raw, path), draw(FACTORS)
        w = v * f
        w = int(w) if isinstance(v, int) and math.isfinite(w) and abs(w) < 2**63 else w
        return Mutant(base, ((path, w),))
    if op == "delete":
        path = draw(st.sampled_from(paths(raw)))
        if len(path) == 1:
            required = path[0] in required_sections(raw)
        else:
            table = schema_of(path[:-1])
            required = table is not None and table[0].get(path[-1], (None, None))[1] is REQUIRED
        named = frozenset([display(path)]) if required else None
        return Mutant(base, ((path, DELETE),), names=named, fails=required)
    if op == "unknown":
        tables = [p for p in paths(raw) if isinstance(_at(raw, p), dict) and schema_of(p)]
        path = draw(st.sampled_from(tables))
        schema, _ = schema_of(path)
        key = draw(st.sampled_from([k for k in [*UNKNOWN_KEYS, ""] if k not in schema]))
        key_path = (*path, key)
        return Mutant(base, ((key_path, draw(HOSTILE)),), names=frozenset([display(key_path)]), fails=True)
    if op == "section":
        name = draw(st.sampled_from(NAMES))
        value = draw(HOSTILE)
        # Not a table (nor, for an [[array]], a list that could hold tables): refused by name.
        bad = not isinstance(value, dict) and not (name in ARRAYS and isinstance(value, list))
        named = frozenset([name, *(f"{name}[{i}]" for i in range(4))]) if bad else None
        return Mutant(base, (((name,), value),), names=named, fails=bad)
    name = draw(st.sampled_from(["bogus", "", "Time", "line\nbreak"]))
    value = draw(st.one_of(st.just({}), HOSTILE))
    return Mutant(base, (((name,), value),), names=frozenset([shown(name)]), fails=True)


def _at(d, path):
    for p in path:
        d = d[p]
    return d


def _vertex(*edits) -> tuple:
    """Edits putting the PD base's nodes on the cell vertices (rows at y = 0, 1, ... mm), with a
    time step the finer vertex grid allows."""
    return ((("discretization", "centring"), "vertex"), (("time", "dt"), DELETE), *edits)


PINNED_FILES = [
    # time.end shorter than one step: no step at all would run.
    Mutant(
        edits=((("time", "steps"), DELETE), (("time", "end"), 0.5 * PD_DT)),
        exit=2,
        says=r"^time\.end: 2\.5e-08 s is shorter than one time step \(5e-08 s\); give time\.end of at least",
    ),
    Mutant(
        edits=((("time", "steps"), DELETE), (("time", "end"), 1e-25)), exit=2, says=r"^time\.end: .* shorter"
    ),
    # One step and a bit: rounded up to two whole steps, and run.
    Mutant(edits=((("time", "steps"), DELETE), (("time", "end"), 1.5 * PD_DT)), exit=0),
    # More than 1e10 steps: refused before the run, naming what asked for them.
    Mutant(
        edits=((("time", "steps"), 20_000_000_000),), exit=2, says=r"^time\.steps: more than 1e\+10 steps"
    ),
    Mutant(
        edits=((("time", "steps"), DELETE), (("time", "dt"), 1e-15), (("time", "end"), 1.0)),
        exit=2,
        says=r"^time\.end: more than 1e\+10 steps of 1e-15 s",
    ),
    # case.name becomes file names in the output folder.
    *(
        Mutant(edits=((("case", "name"), name),), exit=2, says=r"^case\.name: .* cannot name files")
        for name in ("a/b", "../escape", "..", "a\\b", "", "x" * 201, "tab\there")
    ),
    Mutant(edits=((("case", "name"), "plate é-2"),), exit=0),
    # A plate 2000 times longer than high (4000 x 2 square cells) runs (the families of such a
    # strip are checked in test_a_plate_of_aspect_ratio_2000_runs_with_the_bonds_of_a_short_one).
    Mutant(
        edits=(
            (("geometry",), {"x": [0.0, 1.0], "y": [0.0, 0.0005]}),
            (("discretization",), {"spacing": 2.5e-4, "horizon_factor": 3.0}),
            (("notch",), DELETE),
            (("time", "dt"), DELETE),
        ),
        exit=0,
    ),
    # Cells more than 1000 times longer than high are refused, naming the node counts.
    Mutant(
        base="fpm",
        edits=((("geometry", "y"), [0.0, 5e-6]),),
        exit=2,
        says=r"^discretization\.nodes: the cells are .* more than 1000 times apart",
    ),
    # A notch along a row of nodes: which side those nodes lie on is undefined, so it is refused
    # with the fix; moved by half a spacing it runs.
    Mutant(
        edits=_vertex(),
        exit=2,
        says=r"^notch\[0\]: passes through node\(s\) at \[0\.0, 0\.005\]; shift it .*half a spacing",
    ),
    Mutant(
        edits=_vertex((("notch", 0, "start"), [0.0, 0.0055]), (("notch", 0, "end"), [0.01, 0.0055])),
        exit=0,
    ),
    # Through nodes in a cell-centred grid (rows at 0.5, 1.5, ... mm), and through one node only.
    Mutant(
        edits=((("notch", 0, "start"), [0.0, 0.0045]), (("notch", 0, "end"), [0.01, 0.0045])),
        exit=2,
        says=r"^notch\[0\]: passes through node",
    ),
    Mutant(
        edits=((("notch", 0, "end"), [0.0105, 0.0055]),), exit=2, says=r"^notch\[0\]: passes through node"
    ),
    Mutant(
        base="fpm",
        edits=((("notch",), [{"start": [0.0, 0.005], "end": [0.01, 0.005]}]),),
        exit=2,
        says=r"^notch\[0\]: passes through node",
    ),
    # A mistyped run.kind in a static case is named as such (not as a missing [time]).
    Mutant(
        base="static", edits=((("run", "kind"), "statc"),), exit=2, says=r"^run\.kind: 'statc' is not one of"
    ),
    Mutant(base="static", edits=((("run",), 1),), exit=2, says=r"^run: expected a table"),
]


def _pin(examples):
    def deco(f):
        for m in reversed(examples):
            f = example(m)(f)
        return f

    return deco


@settings(max_examples=250, **SETTINGS)
@_pin(PINNED_FILES)
@given(file_mutants())
def test_a_mutated_case_file_runs_or_fails_with_one_line_naming_the_key(capfd, m):
    drive(m, capfd)


@settings(max_examples=100, **SETTINGS)
@given(mutated_case())
def test_a_case_file_with_several_mutations_runs_or_fails_with_one_line_naming_a_key(capfd, raw):
    """The in-process fuzzer's mutants (up to four edits, VTU series and checkpoints as they
    come) through the command line: any key of the case may be named, as the first of several
    errors stops the others."""
    drive(Mutant(table=raw), capfd)


# --- --set overrides -----------------------------------------------------------------------------
SET_KEYS = [f"{s}.{k}" for s, keys in SECTIONS.items() for k in keys] + [
    f"{a}.{i}.{k}" for a, keys in ARRAYS.items() for k in keys for i in range(3)
]
# Keys no case has: wrong nesting, empty parts, unknown names, line breaks.
ODD_KEYS = [
    *("time", "output", "bogus", "time.", ".dt", "time..dt", "time.dt.x", "time.dt.0"),
    *("traction.9.value", "traction.x.value", "traction.-1.value", "notch.0", "notch.0.start.0"),
    *("notch.start", "traction.value", "bogus.x", "time.bogus", "case.name.x", "TIME.DT"),
    *("time. dt", "line\nbreak.x", "time.line\nbreak", "geometry.x.0", "output.0.x"),
    *("notch.0.start.x", "run.kind.static", "material.E.value", "material.E\n"),
]
SET_VALUES = [
    *("", "=", "[", "]", "{", "nan", "inf", "-inf", "1e400", '"x"', "'x'", "[1,2,3]", "[0, 1]"),
    *("[1, 0]", "[0.0, 0.005]", "{}", "{a = 1}", "true", "false", "0", "-1", "1", "3", "2.5"),
    *("1e-9", "5e-8", "2e-7", "1e-300", "20000000000", "x", "top", "vertex", "static", "fpm"),
    *("coupled", "ramp", '"a/b"', "../x", "1979-05-27", "08:00:00", "3\nx = 1", "0x10", "é"),
    *("[[0,0],[1,1],[0,1]]", "a=b", "# c", "1 # c", " 3 ", "-", "--set"),
]
# What a command line can carry: no NUL, no lone surrogate.
ARG_TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=5)
SET_VALUE = st.one_of(
    st.sampled_from(SET_VALUES),
    st.floats().map(repr),
    st.integers(-(2**70), 2**70).map(str),
    ARG_TEXT,
)
KINDS = {f"{s}.{k}": spec[0] for s, keys in SECTIONS.items() for k, spec in keys.items()} | {
    f"{a}.{k}": spec[0] for a, keys in ARRAYS.items() for k, spec in keys.items()
}


def as_toml_value(text: str):
    """A --set value as the command line documents it: a TOML value, else the bare text."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return parsed["v"] if list(parsed) == ["v"] else text


def _boundaries(key: str) -> set[str]:
    """The key and each of its leading parts ("a.b.c", "a.b", "a"), each as the override's
    key ("traction.0.value", quoted whole) and as the case's ("traction[0].value", each part
    quoted)."""
    parts = key.split(".")
    return {f(parts[:n]) for n in range(1, len(parts) + 1) for f in (lambda h: shown(".".join(h)), display)}


def set_mutant(base: str, item: str) -> Mutant:
    """One --set item and what it must give."""
    key, _, text = item.partition("=")
    given, norm = key.strip(), key.strip().replace("__", ".")
    if "=" not in item or not given:
        return Mutant(base, sets=(item,), names=frozenset([f"--set {shown(item)}"]), fails=True)
    parts = norm.split(".")
    if norm in SET_KEYS:
        entries = len(BASES[base].get(parts[0], [])) if len(parts) == 3 else None
        if entries is not None and int(parts[1]) >= entries:  # no such entry
            return Mutant(base, sets=(item,), names=frozenset([shown(given)]), fails=True)
        named = frozenset([shown(given), display(parts)])
        if wrong_type(KINDS[f"{parts[0]}.{parts[-1]}"], as_toml_value(text.strip())):
            return Mutant(base, sets=(item,), names=named, fails=True)
        # A value of the right kind may still be refused, then under this or another key.
        return Mutant(base, sets=(item,), hints=named)
    # Not a key of the schema: refused, naming the key or the part of it that is wrong. A
    # section's name alone takes a whole table, which may be valid.
    named = frozenset(_boundaries(norm) | {shown(given)})
    return Mutant(base, sets=(item,), names=named, fails=len(parts) > 1 or norm not in NAMES)


@st.composite
def set_mutants(draw) -> Mutant:
    base = draw(st.sampled_from(sorted(BASES)))
    keys = st.one_of(st.sampled_from(SET_KEYS), st.sampled_from(ODD_KEYS))
    items = draw(
        st.lists(
            st.one_of(st.tuples(keys, SET_VALUE).map("=".join), st.sampled_from(["", "=", "=1", "time.dt"])),
            min_size=1,
            max_size=3,
        )
    )
    return sets_mutant(base, items)


def sets_mutant(base: str, items) -> Mutant:
    if len(items) == 1:
        return set_mutant(base, items[0])
    # The first bad item stops the others: any of their keys, or any key of the case.
    each = [set_mutant(base, item) for item in items]
    return Mutant(base, sets=tuple(items), hints=frozenset().union(*(e.names or e.hints for e in each)))


def pinned(*items, base="pd", exit, says=None) -> Mutant:
    """A pinned command line: its exit status and error line, besides what any such line must."""
    return replace(sets_mutant(base, items), exit=exit, says=says)


PINNED_SETS = [
    # More than 1e10 steps.
    pinned("time.steps=20000000000", exit=2, says=r"^time\.steps: more than 1e\+10 steps"),
    pinned("time.dt=1e-15", "time.steps=20000000000", exit=2, says=r"^time\.steps: more than 1e\+10"),
    # time.end shorter than one step.
    pinned("time.end=1e-12", base="fpm", exit=2, says=r"^time\.end: 1e-12 s is shorter than one time step"),
    pinned("time.steps=3.5", exit=2, says=r"^time\.steps: expected an integer, got 3\.5"),
    pinned("time.dt=1e-9", "time.steps=3", exit=0),
    # case.name with a slash.
    pinned("case.name=a/b", exit=2, says=r"^case\.name: 'a/b' cannot name files"),
    pinned('case.name="../escape"', exit=2, says=r"^case\.name: '\.\./escape' cannot name files"),
    # Hostile values: what is no TOML value is the bare text, refused by the key's type.
    pinned("time.dt=", exit=2, says=r"^time\.dt: expected a finite number, got ''"),
    pinned("time.dt==", exit=2, says=r"^time\.dt: expected a finite number, got '='"),
    pinned("time.dt=[", exit=2, says=r"^time\.dt: expected a finite number, got '\['"),
    pinned("time.dt=nan", exit=2, says=r"^time\.dt: expected a finite number, got nan"),
    pinned("time.dt=1e400", exit=2, says=r"^time\.dt: expected a finite number, got inf"),
    pinned('time.dt="x"', exit=2, says=r"^time\.dt: expected a finite number, got 'x'"),
    pinned("time.dt=-1", exit=2, says=r"^time\.dt: must be positive"),
    pinned("geometry.x=[1,2,3]", exit=2, says=r"^geometry\.x: expected two numbers"),
    # The rest of a value is not dropped: "3\nx = 1" is no number.
    pinned("time.steps=3\nx = 1", exit=2, says=r"^time\.steps: expected an integer, got '3\\nx = 1'"),
    # Unknown keys and wrong nesting.
    pinned("time.bogus=1", exit=2, says=r"^time\.bogus: unknown key; allowed keys are"),
    pinned("bogus.x=1", exit=2, says=r"^bogus: unknown section"),
    pinned("time=1", exit=2, says=r"^time: expected a table, got 1"),
    pinned("time={steps = 3, dt = 1e-9}", exit=0),
    pinned("time.dt.x=1", exit=2, says=r"^time\.dt\.x: 'dt' is a value, not a table; set time\.dt whole"),
    pinned("notch.0.start.0=0.001", exit=2, says=r"^notch\.0\.start\.0: 'start' is a value"),
    pinned(
        "traction.9.value=[0, 1]",
        exit=2,
        says=r"^traction\.9\.value: no entry 9 in \[\[traction\]\] \(it has 2\)",
    ),
    pinned(
        "traction.value=[0, 1]", exit=2, says=r"^traction\.value: name the entry, e\.g\. traction\.0\.value"
    ),
    pinned("notch.0=1", exit=2, says=r"^notch\.0: an entry of \[\[notch\]\] is a table; set one of its keys"),
    pinned(
        "notch.0.start=[0, 0]",
        base="fpm",
        exit=2,
        says=r"^notch\.0\.start: no entry 0 in \[\[notch\]\] \(it has 0\)",
    ),
    pinned("time..dt=1", exit=2, says=r"^time\.\.dt: a dotted key with an empty part"),
    pinned("=1", exit=2, says=r"^--set =1: expected key=value"),
    pinned("time.dt", exit=2, says=r"^--set time\.dt: expected key=value"),
    pinned("line\nbreak.x=1", exit=2, says=r"^'line\\nbreak': unknown section"),
    # A notch moved onto a node row.
    pinned(
        "notch.0.start=[0.0, 0.0045]",
        "notch.0.end=[0.01, 0.0045]",
        exit=2,
        says=r"^notch\[0\]: passes through",
    ),
]


@settings(max_examples=250, **SETTINGS)
@_pin(PINNED_SETS)
@given(set_mutants())
def test_set_overrides_run_or_fail_with_one_line_naming_the_key(capfd, m):
    drive(m, capfd)


# --- case files that are not UTF-8 text ----------------------------------------------------------
PD_TEXT = provenance.dumps_toml(BASES["pd"])
# Bytes no UTF-8 text holds at that place: 0xff and 0xfe (never in UTF-8; a UTF-16 byte-order
# mark), a lone continuation byte, a lead byte with no continuation, an overlong "/", an
# encoded surrogate, a code point above U+10FFFF, Latin-1 "é" and "µ".
BAD_BYTES = [
    b"\xff",
    b"\xfe",
    b"\x80",
    b"\xc3",
    b"\xc0\xaf",
    b"\xed\xa0\x80",
    b"\xf4\x90\x80\x80",
    b"\xe9",
    b"\xb5",
]


def not_utf8(data: bytes, byte: int, line: int, column: int) -> Mutant:
    """A file whose first byte that is no UTF-8 is `byte` at `line`, `column` (in characters)."""
    says = (
        rf"^case file: {{path}} is not UTF-8 text \(byte 0x{byte:02x} at line {line}, column {column}\); "
        "save it as UTF-8$"
    )
    return Mutant(data=data, exit=2, says=says)


@st.composite
def byte_mutants(draw) -> Mutant:
    """A byte sequence that is no UTF-8 put into the text, after some valid non-ASCII text (the
    column counts characters, not bytes)."""
    pos = draw(st.integers(0, len(PD_TEXT)))
    before = draw(st.sampled_from(["", "é", "µs", "日本", "\U0001f600"]))
    bad = draw(st.sampled_from(BAD_BYTES))
    head = PD_TEXT[:pos]
    data = head.encode() + before.encode() + bad + PD_TEXT[pos:].encode()
    line = head.count("\n") + 1
    column = len(head.rsplit("\n", 1)[-1]) + len(before) + 1
    return not_utf8(data, bad[0], line, column)


PINNED_BYTES = [
    # A Latin-1 (or Windows-1252) name in [case]: the raw bytes "\xff\xfe".
    not_utf8(PD_TEXT.replace('name = "pd"', 'name = "\xff\xfe"').encode("latin-1"), 0xFF, 2, 9),
    not_utf8(b'[case]\nname = "\xff\xfe"\n', 0xFF, 2, 9),
    # A Latin-1 comment: "µ" is 0xb5, and what precedes it on the line is ASCII.
    not_utf8(("# dt in µs\n" + PD_TEXT).encode("latin-1"), 0xB5, 1, 9),
    # UTF-16, as some Windows tools write text: its byte-order mark is the first bad byte.
    not_utf8(PD_TEXT.encode("utf-16"), 0xFF, 1, 1),
    # Valid UTF-8 with non-ASCII text runs; so does a UTF-8 byte-order mark.
    Mutant(
        data=(
            '# dt in µs, é\n[case]\ndescription = "µ-plate, é"\n' + PD_TEXT.replace("[case]\n", "")
        ).encode(),
        exit=0,
    ),
    Mutant(data=("\ufeff" + PD_TEXT).encode(), exit=0),
    # Not valid TOML, and empty: one line naming the file, or the first missing section.
    Mutant(data=b"[case\n", exit=2, says=r"^case file: {path} is not valid TOML: "),
    Mutant(data=b"", exit=2, says=r"^geometry: missing section \[geometry\]$"),
]


@settings(max_examples=60, **SETTINGS)
@_pin(PINNED_BYTES)
@given(byte_mutants())
def test_a_case_file_that_is_not_utf8_is_one_line_naming_the_file_and_the_byte(capfd, m):
    drive(m, capfd)


# --- a long strip -----------------------------------------------------------------------------
def test_a_plate_of_aspect_ratio_2000_runs_with_the_bonds_of_a_short_one(capfd):
    """A strip two cells high and up to 4000 long runs, and its bonds grow by the same count per
    column as the strip lengthens: the neighbour search finds every node's family whatever the
    plate's aspect ratio (one bin row across the height, thousands along it)."""
    bonds = {}
    for cells in (1000, 2000, 4000):
        strip = Mutant(
            edits=(
                (("geometry",), {"x": [0.0, cells * 2.5e-4], "y": [0.0, 5e-4]}),
                (("discretization",), {"spacing": 2.5e-4, "horizon_factor": 3.0}),
                (("notch",), DELETE),
                (("time", "dt"), DELETE),
            ),
            exit=0,
        )
        _, _, summary = drive(strip, capfd)
        assert summary["nodes"] == 2 * cells
        bonds[cells] = summary["bonds"]
    per_column = (bonds[2000] - bonds[1000]) / 1000
    assert bonds[4000] - bonds[2000] == 2000 * per_column, bonds
    # Horizon 3 spacings, two rows: a node meets the 2 x 7 nodes within 3.5 spacings of it along
    # the strip, less itself, and half of that is one node's share of the (undirected) bonds.
    assert per_column == (2 * 7 - 1), bonds
