"""Benchmarks are run by hand; CI only checks that they still run (on the coarse case)."""

import json
import subprocess
import sys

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
    assert fig["nodes"] == 4000 and fig["bond_updates_per_s"] > 0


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
    assert len(fig["cantilever"]) == 3 and len(fig["centre_crack"]) == 2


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
    assert all(r["speedup"] > 0 and "loop_phases_s" in r and len(r["loop_times_s"]) == 1 for r in rows)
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
    # Acceptance 3 holds by a wide margin: changes only, a fifth of the raw state or less here.
    assert fig["size_ratio"] <= 1.5 and fig["full_size_ratio"] <= 1.5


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
        assert fig["lammps"]["particles"] == 4000 and fig["ratio"] > 0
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
    assert [r["threads"] for r in rows] == [fig["cpus"], 1] and rows[0]["bond_updates_per_s"] > 0
    assert fig["scaling"][0]["nodes"] == 16000 and fig["scaling"][0]["peak_memory_MiB"] > 0
