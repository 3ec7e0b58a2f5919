"""Benchmarks are run by hand; CI checks that they still run (on the coarse case) and that the
figures they print are the quantities they say, computed from the runs' own counts (never a
wall-clock bound: the machine's speed is not a property of the code)."""

import json
import math
import subprocess
import sys

import pytest

from conftest import EXAMPLES, ROOT


def test_bench_script_runs_and_prints_its_figures(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benches" / "bench_ha_bobaru.py"),
            "--case",
            str(EXAMPLES / "ha_bobaru_2010_coarse.toml"),
            "--repeat",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    for word in ("nodes", "loop", "whole process", "bond updates", "bytes per", "peak memory"):
        assert word in r.stdout
    fig = json.loads(out.read_text())
    assert fig["nodes"] == 4000 and fig["steps"] == 920
    # "directed bonds x steps / loop": each bond is updated from both ends every step.
    assert fig["bond_updates_per_s"] == pytest.approx(2 * fig["bonds"] * fig["steps"] / fig["loop_s_median"])
    assert fig["branching_x_m"] == pytest.approx(0.0695)  # the run the bench times is the benchmark


def test_fpm_convergence_bench_runs(tmp_path):
    out = tmp_path / "fpm.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benches" / "bench_fpm_convergence.py"), "--quick", "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "Timoshenko" in r.stdout and "Centre crack" in r.stdout
    fig = json.loads(out.read_text())
    assert [r["cells_y"] for r in fig["cantilever"]] == [8, 16, 32]
    assert [r["cells_per_a"] for r in fig["centre_crack"]] == [2, 4, 8]
    # The order column is log2 of the ratio of successive errors.
    e = [r["error_l2"] for r in fig["cantilever"]]
    assert [r["order"] for r in fig["cantilever"][1:]] == pytest.approx(
        [math.log2(e[0] / e[1]), math.log2(e[1] / e[2])]
    )


def test_coupling_bench_runs(tmp_path):
    out = tmp_path / "coupling.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benches" / "bench_coupling.py"), "--small", "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())
    assert [r["model"] for r in rows] == ["all-PD", "Model I"] and rows[1]["pd_fraction_initial"] < 0.6


def test_switching_bench_runs(tmp_path):
    out = tmp_path / "switching.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benches" / "bench_switching.py"),
            "--small",
            "--repeat",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "where the loop time goes" in r.stdout
    rows = json.loads(out.read_text())
    assert [r["label"] for r in rows][:4] == ["all-PD", "Model I", "Model II", "Model III"]
    # The speed-up is all-PD's loop time over the row's (one run each here).
    for r in rows:
        assert r["speedup"] == pytest.approx(rows[0]["loop_time_s"] / r["loop_time_s"])
        assert "loop_phases_s" in r and r["loop_times_s"] == [r["loop_time_s"]]
    assert all(r["best_loop_time_s"] == r["loop_time_s"] and r["speedup_best"] == r["speedup"] for r in rows)
    # The literal relative-displacement measure switches far more of the plate (SPEC 3.3).
    assert rows[4]["pd_fraction_final"] > rows[2]["pd_fraction_final"] + 0.2


def test_checkpoint_bench_runs(tmp_path):
    out = tmp_path / "checkpoint.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benches" / "bench_checkpoint.py"), "--small", "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "raw state" in r.stdout and "write cost" in r.stdout
    fig = json.loads(out.read_text())
    assert fig["nodes"] == 4000 and fig["checkpoints_written"] == 5
    # The bond arrays are most of the raw state, and a checkpoint stores only their entries that
    # changed: 0.20 of the raw state on this grid (0.10 on the 64,000-node one, whose node arrays
    # weigh less beside its bonds). Stored whole, they alone would make it 0.9 or more.
    assert fig["size_ratio"] < 0.25
    assert fig["full_size_ratio"] > 0.9


def test_lammps_side_by_side_bench_runs(tmp_path):
    # LAMMPS is not installed in CI (the script then runs the Peripoint side only); where it
    # is, the 4,000-particle variant takes a few seconds.
    out = tmp_path / "lammps.json"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benches" / "bench_lammps.py"),
            "--dx",
            "1.0",
            "--no-install",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    fig = json.loads(out.read_text())
    assert fig["peripoint"]["nodes"] == 4000 and fig["peripoint_matched"]["wall_s"] > 0
    if "lammps" in fig:
        assert fig["lammps"]["particles"] == 4000
        assert fig["ratio"] == pytest.approx(fig["lammps"]["wall_s"] / fig["peripoint"]["wall_s"])
    else:
        assert "LAMMPS             not available" in r.stdout


def test_performance_bench_runs(tmp_path):
    out = tmp_path / "perf.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benches" / "bench_performance.py"), "--small", "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "Scaling" in r.stdout and "G bond upd/s" in r.stdout
    fig = json.loads(out.read_text())
    rows = fig["benchmark"]
    assert [r["threads"] for r in rows] == [fig["cpus"], 1]
    for r in rows:
        assert r["bond_updates_per_s"] == pytest.approx(r["directed_bonds"] * r["steps"] / r["loop_s"])
    assert fig["scaling"][0]["nodes"] == 16000 and fig["scaling"][0]["peak_memory_MiB"] > 0


def test_crack_analysis_bench_runs(tmp_path):
    out = tmp_path / "crack.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benches" / "bench_crack.py"), "--repeat", "3", "--json", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    fig = json.loads(out.read_text())
    assert fig["nodes"] == 64000 and fig["tips"] == 2 and fig["calls"] == 3
    assert "ms per call" in r.stdout and fig["fastest_s"] <= fig["median_s"]
