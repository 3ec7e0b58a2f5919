"""Case-file validation: every malformed file gives a one-line error naming the key."""

import subprocess
import sys

import pytest

import peripoint
from conftest import EXAMPLES
from peripoint.case import load_case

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


def test_examples_are_valid():
    for p in EXAMPLES.glob("*.toml"):
        load_case(p)
