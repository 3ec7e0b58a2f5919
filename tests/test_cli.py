"""The `peripoint` command line."""

import json
import subprocess
import sys

from conftest import EXAMPLES


def test_run_with_overrides_prints_one_line_report(tmp_path):
    out = tmp_path / "o"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "peripoint.cli",
            "run",
            str(EXAMPLES / "ha_bobaru_2010_coarse.toml"),
            "--out",
            str(out),
            "--set",
            "time.end=5e-6",
            "--set",
            "output.frames=5",
            "--set",
            "case.name=short",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("short: 4000 nodes") and str(out) in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 100
    assert (out / "short.pvd").exists() and len(list(out.glob("short_*.vtu"))) == 6


def test_bad_override_names_the_key(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "peripoint.cli",
            "run",
            str(EXAMPLES / "ha_bobaru_2010_coarse.toml"),
            "--out",
            str(tmp_path),
            "--set",
            "time.dtt=1e-9",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "time.dtt" in r.stderr
