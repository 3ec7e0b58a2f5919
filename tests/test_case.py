"""Case-file validation: every malformed file gives a one-line error naming the key."""

import copy
import subprocess
import sys
from typing import get_args

import pydantic
import pytest

import peripoint
from conftest import EXAMPLES, ROOT
from peripoint.case import ARRAYS, SECTIONS, Case, case_reference, load_case, reference_header, validate
from peripoint.cli import main

# (what is wrong, edit of the coarse example, words the message must contain)
BAD = [
    (
        "missing material",
        lambda t: t.split("[material]")[0] + "[[notch]]" + t.split("[[notch]]", 1)[1],
        "material",
    ),
    ("negative E", lambda t: t.replace("E = 65.0e9", "E = -65.0e9"), "material.E"),
    ("dt above stable", lambda t: t.replace("dt = 50.0e-9", "dt = 500.0e-9"), "time.dt"),
    (
        "notch outside body",
        lambda t: t.replace("start = [0.0, 0.02]", "start = [-0.01, 0.02]"),
        "notch[0].start",
    ),
    ("unknown key", lambda t: t.replace("G0 = 204.0", "G0 = 204.0\nYoung = 1.0"), "material.Young"),
    ("unknown section", lambda t: t + "\n[solver]\nx = 1\n", "solver"),
    ("empty region", lambda t: t + "\n[[no_fail]]\nx = [0.2, 0.3]\n", "no_fail[2]"),
    ("nu not 1/3", lambda t: t.replace("nu = 0.3333333333333333", "nu = 0.25"), "material.nu"),
    ("G0 and s0", lambda t: t.replace("G0 = 204.0", "G0 = 204.0\ns0 = 1e-3"), "material.G0"),
    ("no end time", lambda t: t.replace("end = 46.0e-6", "# no end"), "time.end"),
    ("bad TOML", lambda t: t.replace("[time]", "[time"), "not valid TOML"),
    (
        "horizon below spacing",
        lambda t: t.replace("horizon = 3.0e-3", "horizon = 0.5e-3"),
        "discretization.horizon",
    ),
    (
        "spacing not a divisor",
        lambda t: t.replace("spacing = 1.0e-3", "spacing = 0.7e-3"),
        "discretization.spacing",
    ),
    ("string for a number", lambda t: t.replace("E = 65.0e9", 'E = "65 GPa"'), "material.E"),
    (
        "unknown edge",
        lambda t: t.replace('edge = "top"\nvalue', 'edge = "middle"\nvalue'),
        "traction[0].edge",
    ),
    ("zero density", lambda t: t.replace("density = 2235.0", "density = 0.0"), "material.density"),
    (
        "threshold out of range",
        lambda t: t.replace("frames = 46", "frames = 46\ndamage_threshold = 1.5"),
        "output.damage_threshold",
    ),
    (
        "ramp without rise time",
        lambda t: t.replace("value = [0.0, 12.0e6]", 'value = [0.0, 12.0e6]\namplitude = "ramp"'),
        "traction[0].rise_time",
    ),
    ("NaN modulus", lambda t: t.replace("E = 65.0e9", "E = nan"), "material.E"),
]


@pytest.mark.parametrize("what,edit,key", BAD, ids=[b[0] for b in BAD])
def test_bad_case_gives_one_line_error_naming_the_key(what, edit, key, coarse_text, write_case, tmp_path):
    path = write_case(edit(coarse_text))
    with pytest.raises(peripoint.CaseError) as err:
        case = load_case(path)
        peripoint.run(case, tmp_path / "out")  # some errors (dt, empty region) show at build time
    msg = str(err.value)
    assert key in msg, msg
    assert "\n" not in msg


def test_cli_prints_one_line_and_exits_2(coarse_text, write_case):
    path = write_case(coarse_text.replace("E = 65.0e9", "E = -1.0"))
    r = subprocess.run(
        [sys.executable, "-m", "peripoint.cli", "run", str(path)], capture_output=True, text=True
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "material.E" in lines[0], r.stderr


def test_defaults_are_filled_and_overrides_apply():
    case = load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **{"time.dt": 2e-8, "output__frames": 7})
    assert case["time"]["dt"] == 2e-8
    assert case["output"]["frames"] == 7
    assert case["output"]["damage_threshold"] == 0.35
    assert case["run"]["threads"] == 0
    case = load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **{"traction.1.value": [0.0, -1e6]})
    assert case["traction"][1]["value"] == [0.0, -1e6]


def test_override_of_a_missing_array_entry_is_an_error():
    with pytest.raises(peripoint.CaseError, match=r"traction\.5\.value"):
        load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **{"traction.5.value": [0, 1]})


def test_a_single_table_of_an_array_section_is_entry_0_for_overrides(tmp_path):
    """[notch] written once as a table is what [[notch]] with one entry is: notch.0.KEY sets it,
    and another entry number is no entry (not a new key "0" that validation then refuses)."""
    text = (EXAMPLES / "ha_bobaru_2010_coarse.toml").read_text(encoding="utf-8")
    single = tmp_path / "single.toml"
    single.write_text(text.replace("[[notch]]", "[notch]"), encoding="utf-8")
    case = load_case(single, **{"notch.0.end": [0.04, 0.02]})
    assert case.notch[0].end == [0.04, 0.02] and len(case.notch) == 1
    with pytest.raises(
        peripoint.CaseError, match=r"^notch\.1\.end: no entry 1 in \[notch\] \(a single table is entry 0\)$"
    ):
        load_case(single, **{"notch.1.end": [0.04, 0.02]})
    with pytest.raises(
        peripoint.CaseError,
        match=r"^notch\.0: \[notch\] is a table; set one of its keys, e\.g\. notch\.0\.start$",
    ):
        load_case(single, **{"notch.0": 1})


def test_examples_are_valid():
    for p in EXAMPLES.rglob("*.toml"):  # examples/compact_tension/ holds a mesh case
        load_case(p)


# A small PD case as tomllib reads it; the edits below break one key each.
SMALL = {
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01]},
    "discretization": {"spacing": 1e-3, "horizon": 3e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"start": [0.0, 0.005], "end": [0.01, 0.005]}],
    "time": {"dt": 5e-8, "steps": 3},
}
# (edit of SMALL, the whole message)
MESSAGES = [
    (("time", "dt", "5e-8"), "time.dt: expected a finite number, got '5e-8'"),
    (("time", "steps", 3.0), "time.steps: expected an integer, got 3.0"),
    (("run", "breaking", 1), "run.breaking: expected true or false, got 1"),
    (("run", "kind", "statc"), "run.kind: 'statc' is not one of 'dynamic', 'static'"),
    (
        ("time", "safety_factor", 1.5),
        "time.safety_factor: must lie in (0, 1] as a fraction of the stable step, got 1.5",
    ),
    (("fpm", "cloud_size", 5), "fpm.cloud_size: must be >= 6 for a quadratic fit, got 5"),
    (("geometry", "thickness", -1e-3), "geometry.thickness: must be positive (m), got -0.001"),
    (
        ("geometry", "x", [0.02, 0.0]),
        "geometry.x: the range [0.02, 0.0] is empty; give [low, high] with high > low",
    ),
    (("geometry", "y", [0.0, "1 cm"]), "geometry.y: expected two numbers [a, b], got [0.0, '1 cm']"),
    (("material", "E", None), "material.E: missing (Young's modulus, in Pa)"),
    (("material", "s0", 1e-3), "material.G0: give either G0 or s0, not both"),
    (
        ("material", "nu", 0.25),
        "material.nu: bond-based PD in plane stress has nu = 1/3, got 0.25; remove the key or set nu = 0.3333333333333333",
    ),
    (("time", None, {"dt": 5e-8}), "time.end: missing; give end or steps"),
    (
        ("switching", "enabled", True),
        "switching.enabled: needs model.kind = 'coupled' (an initial [[pd_zone]] and FPM elsewhere)",
    ),
    (
        ("notch", 0, {"start": [0.03, 0.005], "end": [0.01, 0.005]}),
        "notch[0].start: point [0.03, 0.005] lies outside the plate x in [0.0, 0.02], y in [0.0, 0.01]; move it inside",
    ),
    (("notch", 0, {"start": [0.0, 0.005]}), "notch[0].end: missing (second end, at the crack tip, in m)"),
    (("notch", 0, 3), "notch[0]: expected a table, got 3"),
    (("notch", None, "x"), "notch: expected one or more [[notch]] tables"),
    (("time", None, 3), "time: expected a table, got 3"),
    (
        ("solver", None, {}),
        "solver: unknown section; allowed sections are body_force, case, constraint, discretization, fpm, geometry, initial_velocity, material, model, no_fail, notch, output, pd_zone, run, switching, time, traction",
    ),
]


# Bodies of other shapes (2D): (sections replaced in SMALL, the whole message).
PLATE = {"x": [0.0, 0.02], "y": [0.0, 0.01]}
HOLE = {"centre": [0.01, 0.005], "radius": 0.002}
SQUARE = [[0.0, 0.0], [0.02, 0.0], [0.02, 0.01], [0.0, 0.01]]
MESSAGES_SHAPES = [
    (
        {"geometry": {"polygon": [[0.0, 0.0], [0.02, 0.01], [0.02, 0.0], [0.0, 0.01]]}},
        "geometry.polygon: not a polygon: Self-intersection at [0.01 0.005]; give the vertices in order around it, each once, without crossings",
    ),
    (
        {"geometry": {"polygon": [[0.0, 0.0], [0.01, 0.005], [0.02, 0.01]]}},
        "geometry.polygon: not a polygon: its points lie on one line (no area); give the vertices in order around it, each once, without crossings",
    ),
    (
        {"geometry": {"polygon": [[0.0, 0.0], [0.02, 0.01]]}},
        "geometry.polygon: expected at least three points [[x, y], ...], got [[0.0, 0.0], [0.02, 0.01]]",
    ),
    (
        {"geometry": {"polygon": SQUARE, "holes": [[[0.03, 0.0], [0.04, 0.0], [0.04, 0.01]]]}},
        "geometry.holes: not a polygon: Hole lies outside shell at [0.03 0]; give the vertices in order around it, each once, without crossings",
    ),
    (
        {"geometry": {**PLATE, "cut": [{"centre": [0.05, 0.005], "radius": 0.002}]}},
        "geometry.cut[0]: does not overlap the body (it lies at (0.05, 0.005) m); move it onto the body or remove it",
    ),
    (
        {"geometry": {**PLATE, "add": [{"x": [0.03, 0.04], "y": [0.0, 0.01]}]}},
        "geometry.add[0]: does not overlap the body (it lies at (0.035, 0.005) m); a body in two pieces would be two bodies with no bond between them: move it onto the body",
    ),
    (
        {"geometry": {**PLATE, "cut": [{"centre": [0.01, 0.005], "radius": 0.0}]}},
        "geometry.cut[0].radius: must be positive (m), got 0.0",
    ),
    (
        {"geometry": {**PLATE, "cut": [{"x": [0.009, 0.011], "y": [-0.001, 0.011]}]}},
        "geometry.cut[0]: cuts the body in pieces, which would share no bond; make it stop inside the body (a crack through it is a [[notch]])",
    ),
    (
        {"geometry": {**PLATE, "cut": [{"x": [-0.01, 0.03], "y": [-0.001, 0.011]}]}},
        "geometry.cut[0]: cuts away the whole body; make it smaller",
    ),
    (
        {"geometry": {**PLATE, **HOLE}},
        "geometry: give exactly one shape: a rectangle (x and y), a polygon (polygon, holes) or a circle (centre and radius)",
    ),
    (
        {"geometry": {"centre": [0.01, 0.005]}},
        "geometry.radius: missing; a circle needs a centre and a radius (m)",
    ),
    (
        {"geometry": {**PLATE, "cut": [1, 2]}},
        "geometry.cut: expected one or more tables of a shape, got [1, 2]",
    ),
    (
        {"geometry": {**PLATE, "cut": [HOLE]}, "notch": [{"start": [0.0, 0.0055], "end": [0.01, 0.0055]}]},
        "notch[0]: reaches outside the body at (0.008064, 0.0055) m; keep the notch within the body",
    ),
    (
        {
            "geometry": {**PLATE, "cut": [HOLE]},
            "notch": [{"points": [[0.0, 0.0055], [0.005, 0.0055], [0.005, 0.012]]}],
        },
        "notch[0].points: reaches outside the body at (0.005, 0.01) m; keep the notch within the body",
    ),
    (
        {"notch": [{"points": [[0.0, 0.0055], [0.005, 0.0055], [0.005, 0.012]]}]},
        "notch[0].points: point [0.005, 0.012] lies outside the plate x in [0.0, 0.02], y in [0.0, 0.01]; move it inside",
    ),
    (
        {"notch": [{"points": [[0.0, 0.0055], [0.005, 0.0055], [0.005, 0.0055]]}]},
        "notch[0].points: points 1 and 2 coincide; each segment needs a length",
    ),
    (
        {"notch": [{"points": [[0.0, 0.0055], [0.005, 0.0055]], "end": [0.005, 0.0055]}]},
        "notch[0].points: give either points or start and end, not both",
    ),
]


@pytest.mark.parametrize(
    "sections,message", MESSAGES_SHAPES, ids=[m[1].split(":")[0] for m in MESSAGES_SHAPES]
)
def test_bad_geometry_is_one_line_naming_the_key_and_the_fix(sections, message):
    with pytest.raises(peripoint.CaseError) as err:
        validate({**copy.deepcopy(SMALL), **copy.deepcopy(sections)})
    assert str(err.value) == message


def _edited(section, key, value) -> dict:
    raw = copy.deepcopy(SMALL)
    if key is None:
        raw[section] = value
    elif value is None:
        del raw[section][key]
    else:
        raw.setdefault(section, {})[key] = value
    return raw


@pytest.mark.parametrize(
    "edit,message", MESSAGES, ids=[m[1].split(":")[0] + " " + str(m[0][-1]) for m in MESSAGES]
)
def test_a_bad_value_is_one_line_naming_the_key_and_the_fix(edit, message):
    with pytest.raises(peripoint.CaseError) as err:
        validate(_edited(*edit))
    assert str(err.value) == message


# A small 3D PD case; the edits below break one key each (`_edited_3d`).
SMALL_3D = {
    "geometry": {"x": [0.0, 0.02], "y": [0.0, 0.01], "z": [0.0, 0.002]},
    "discretization": {"spacing": 1e-3, "horizon": 3e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "notch": [{"start": [0.0, 0.005], "end": [0.01, 0.005]}],
    "traction": [{"edge": "top", "value": [0.0, 12e6, 0.0]}],
    "constraint": [{"edge": "back", "displacement": 0.0}],
    "time": {"dt": 5e-8, "steps": 3},
}
MESSAGES_3D = [
    (
        ("material", "nu", 1.0 / 3.0),
        "material.nu: bond-based PD in 3D has nu = 1/4, got 0.3333333333333333; remove the key or set nu = 0.25",
    ),
    (
        ("geometry", "thickness", 2e-3),
        "geometry.thickness: a 3D body's thickness is z1 - z0 of geometry.z; remove the key",
    ),
    (("material", "plane", "stress"), "material.plane: a 2D assumption; remove the key for a 3D body"),
    (
        ("switching", "enabled", True),
        "switching.enabled: needs model.kind = 'coupled' (an initial [[pd_zone]] and FPM elsewhere)",
    ),
    (
        ("discretization", None, {"nodes": [20, 10], "horizon": 3e-3}),
        "discretization.nodes: a 3D body takes 3 node counts [nx, ny, nz], got [20, 10]",
    ),
    (
        ("traction", 0, {"edge": "top", "value": [0.0, 12e6]}),
        "traction[0].value: a 3D body takes 3 components [x, y, z], got [0.0, 12000000.0]",
    ),
    (
        ("constraint", 0, {"edge": "back", "component": "both", "displacement": 0.0}),
        "constraint[0].component: ambiguous in 3D; give 'x', 'y', 'z' or 'all'",
    ),
    (
        ("notch", 0, {"start": [0.0, 0.005], "end": [0.01, 0.005], "z": [0.001, 0.003]}),
        "notch[0].z: [0.001, 0.003] reaches outside the body z in [0.0, 0.002]; keep it within",
    ),
    (
        ("geometry", "z", [0.002, 0.0]),
        "geometry.z: the range [0.002, 0.0] is empty; give [low, high] with high > low",
    ),
    (
        ("traction", 0, {"edge": "top", "value": [0.0, 1.0, 2.0, 3.0]}),
        "traction[0].value: expected two or three numbers [x, y] or [x, y, z], got [0.0, 1.0, 2.0, 3.0]",
    ),
]
MESSAGES_2D_ONLY = [
    (
        ("traction", 0, {"edge": "front", "value": [0.0, 12e6]}),
        "traction[0].edge: 'front' is a face of a 3D body (geometry.z); use 'top', 'bottom', 'left' or 'right'",
    ),
    (
        ("notch", 0, {"start": [0.0, 0.005], "end": [0.01, 0.005], "z": [0.0, 0.001]}),
        "notch[0].z: a z extent needs a 3D body (geometry.z); remove it",
    ),
    (
        ("traction", 0, {"edge": "top", "value": [0.0, 12e6, 0.0]}),
        "traction[0].value: a 2D body takes 2 components [x, y], got [0.0, 12000000.0, 0.0]",
    ),
    (
        ("discretization", None, {"nodes": [20, 10, 2], "horizon": 3e-3}),
        "discretization.nodes: a 2D body takes 2 node counts [nx, ny], got [20, 10, 2]",
    ),
]


def _edited_3d(section, key, value) -> dict:
    raw = copy.deepcopy(SMALL_3D)
    if key is None:
        raw[section] = value
    elif isinstance(key, int):
        raw[section][key] = value
    else:
        raw.setdefault(section, {})[key] = value
    return raw


@pytest.mark.parametrize("edit,message", MESSAGES_3D, ids=[m[1].split(":")[0] for m in MESSAGES_3D])
def test_a_bad_3d_value_is_one_line_naming_the_key_and_the_fix(edit, message):
    with pytest.raises(peripoint.CaseError) as err:
        validate(_edited_3d(*edit))
    assert str(err.value) == message


@pytest.mark.parametrize("edit,message", MESSAGES_2D_ONLY, ids=[m[1].split(":")[0] for m in MESSAGES_2D_ONLY])
def test_a_3d_key_in_a_2d_case_is_one_line_naming_it(edit, message):
    raw = copy.deepcopy(SMALL)
    section, key, value = edit
    if isinstance(key, int):
        raw[section] = raw.get(section, [value])
        raw[section][key] = value
    else:
        raw[section] = value
    with pytest.raises(peripoint.CaseError) as err:
        validate(raw)
    assert str(err.value) == message


def test_a_3d_fpm_cloud_needs_ten_nodes_and_defaults_to_the_engines_size():
    raw = _edited_3d("model", "kind", "fpm")
    assert validate(copy.deepcopy(raw)).fpm.cloud_size == peripoint._core.DEFAULT_CLOUD_SIZE_3D == 27
    raw["fpm"] = {"cloud_size": 9}
    with pytest.raises(peripoint.CaseError) as err:
        validate(raw)
    assert (
        str(err.value)
        == "fpm.cloud_size: a quadratic fit in 3D needs at least 10 nodes, got 9; the default is 27"
    )


def test_a_3d_body_defaults_to_nu_one_quarter_and_constraints_on_every_component():
    case = validate(copy.deepcopy(SMALL_3D))
    assert case.geometry.dimension == 3
    assert case.material.nu == 0.25
    assert case.constraint[0].component == "all"
    assert validate(copy.deepcopy(SMALL)).geometry.dimension == 2


def test_a_misspelt_key_is_named_rather_than_the_key_it_hides():
    raw = copy.deepcopy(SMALL)
    raw["material"]["Young"] = raw["material"].pop("E")
    with pytest.raises(peripoint.CaseError, match=r"^material\.Young: unknown key; allowed keys are E, G0, "):
        validate(raw)


def test_the_case_is_typed_and_validated_once():
    case = validate(copy.deepcopy(SMALL))
    assert case.time.dt == case["time"]["dt"] == 5e-8
    assert case.notch[0].end == case["notch"][0]["end"] == [0.01, 0.005]
    assert isinstance(case.geometry.x[1], float) and case.output.frames == 50
    with pytest.raises(pydantic.ValidationError):  # frozen: no change after validation
        case.time.dt = 1e-9
    assert validate(case.data).data == case.data


def test_every_key_has_a_type_default_unit_and_help():
    for name, field in Case.model_fields.items():
        assert field.description, name
        table = get_args(field.annotation)[0] if name in ARRAYS else field.annotation
        for key, info in table.model_fields.items():
            assert info.description and "unit" in info.json_schema_extra, f"{name}.{key}"
    for section, keys in {**SECTIONS, **ARRAYS}.items():
        for key, spec in keys.items():
            assert spec.written and spec.help, f"{section}.{key}"


def test_the_case_reference_is_written_from_the_schema(capsys):
    """docs/case-reference.md is the output of `peripoint case-reference`; after a change of the
    schema, write it again with `peripoint case-reference > docs/case-reference.md`."""
    assert main(["case-reference"]) == 0
    written = capsys.readouterr().out
    assert written == case_reference()
    on_disk = (ROOT / "docs" / "case-reference.md").read_text(encoding="utf-8")
    assert on_disk == written, (
        "docs/case-reference.md is stale: run peripoint case-reference > docs/case-reference.md"
    )
    for section, keys in {**SECTIONS, **ARRAYS}.items():
        header = f"## {reference_header(section)}\n"
        block = written.split(header, 1)[1].split("\n## ", 1)[0]
        for key, spec in keys.items():
            assert f"| `{key}` | {spec.written} |" in block and spec.help in block, f"{section}.{key}"
