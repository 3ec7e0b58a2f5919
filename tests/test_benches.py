"""Benchmarks are run by hand; CI checks that they still run (at reduced sizes), that the results
file each writes has the shared header (commit, CPU, threads, command, date, size) and figures
that agree with what the run printed and computed from its own counts (never a wall-clock bound:
the machine's speed is not a property of the code), that a reduced run leaves the committed
results files alone, and that the README's headline table is the one benches/headline.py
renders from those files."""

from __future__ import annotations

import datetime
import json
import math
import os
import re
import shlex
import subprocess
import sys

import pytest

from conftest import EXAMPLES, ROOT
from peripoint import provenance

BENCHES = ROOT / "benches"
RESULTS = BENCHES / "results"
HEADER = (
    "bench",
    "command",
    "commit",
    "dirty",
    "cpu",
    "cpus",
    "threads",
    "date",
    "size",
    "full_size",
    "figures",
)
sys.path.insert(0, str(BENCHES))
import headline  # noqa: E402  (benches/ is not a package)


def committed(name: str):
    """The committed results file's bytes and modification time (None when there is none)."""
    path = RESULTS / f"{name}.json"
    return (path.read_bytes(), path.stat().st_mtime_ns) if path.exists() else None


def run_bench(name: str, args: list[str], tmp_path) -> tuple[str, dict]:
    """Run benches/NAME.py with `args` and --results tmp_path; check the results file's header
    against this run and return the printed text and the document."""
    before = committed(name)
    argv = [*args, "--results", str(tmp_path)]
    r = subprocess.run(
        [sys.executable, str(BENCHES / f"{name}.py"), *argv], capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stderr
    # A reduced run writes where it is told, and never over the committed full-size results.
    assert committed(name) == before
    doc = json.loads((tmp_path / f"{name}.json").read_text())
    assert set(HEADER) <= doc.keys()
    assert doc["bench"] == name and doc["full_size"] is False
    assert doc["command"] == shlex.join(["python", f"benches/{name}.py", *argv])
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    if commit:
        assert doc["commit"] == commit and isinstance(doc["dirty"], bool)
    assert doc["cpu"] == provenance.cpu_model() and doc["cpus"] == os.cpu_count()
    when = datetime.datetime.fromisoformat(doc["date"])
    assert abs(datetime.datetime.now(datetime.UTC) - when) < datetime.timedelta(hours=1)
    assert len(doc["load_average"]) == 3 and min(doc["load_average"]) >= 0
    # The header is printed as it is written.
    out = r.stdout
    assert f"command  {doc['command']}" in out
    assert f"machine  {doc['cpu']} ({doc['cpus']} cpus), {doc['threads']} threads" in out
    assert f"size     {doc['size']} (reduced)" in out
    assert f"results  {tmp_path / (name + '.json')}" in out
    return out, doc


def printed(out: str, pattern: str) -> str:
    m = re.search(pattern, out)
    assert m, f"{pattern!r} not in the bench's output:\n{out}"
    return m.group(1)


def test_ha_bobaru_bench(tmp_path):
    case = EXAMPLES / "ha_bobaru_2010_coarse.toml"
    out, doc = run_bench("bench_ha_bobaru", ["--case", str(case), "--repeat", "1"], tmp_path)
    fig = doc["figures"]
    assert (
        fig["nodes"] == 4000
        and fig["steps"] == 920
        and fig["case_file"] == "examples/ha_bobaru_2010_coarse.toml"
    )
    assert doc["threads"] == fig["threads"] == os.cpu_count()
    assert doc["size"] == "4,000 nodes, 920 steps, median of 1"
    # "directed bonds x steps / loop": each bond is updated from both ends every step.
    assert fig["bond_updates_per_s"] == pytest.approx(2 * fig["bonds"] * fig["steps"] / fig["loop_s_median"])
    assert fig["process_wall_s_all"] == [round(fig["process_wall_s_median"], 3)]
    assert float(printed(out, r"loop +([\d.]+) s")) == round(fig["loop_s_median"], 2)
    assert float(printed(out, r"bond updates +(\d+) M/s")) == round(fig["bond_updates_per_s"] / 1e6)
    # The run the bench times is the benchmark: its crack is the coarse case's.
    assert fig["branching_x_m"] == pytest.approx(0.0695) and len(fig["tips_final_m"]) == 2
    assert "branching at x = 69.5 mm" in out


def test_fpm_convergence_bench(tmp_path):
    out, doc = run_bench("bench_fpm_convergence", ["--quick"], tmp_path)
    assert "Timoshenko" in out and "Centre crack" in out
    fig = doc["figures"]
    assert [r["cells_y"] for r in fig["cantilever"]] == [8, 16, 32]
    assert [r["cells_per_a"] for r in fig["centre_crack"]] == [2, 4, 8]
    # The order column is log2 of the ratio of successive errors (none for the first row).
    e = [r["error_l2"] for r in fig["cantilever"]]
    assert fig["cantilever"][0]["order"] is None
    assert [r["order"] for r in fig["cantilever"][1:]] == pytest.approx(
        [math.log2(e[0] / e[1]), math.log2(e[1] / e[2])]
    )
    assert doc["size"].startswith("cantilever 8, 16, 32 cells in depth")


def test_coupling_bench(tmp_path):
    out, doc = run_bench("bench_coupling", ["--small"], tmp_path)
    rows = doc["figures"]
    assert [r["model"] for r in rows] == ["all-PD", "Model I"] and rows[1]["pd_fraction_initial"] < 0.6
    assert rows[0]["speedup"] == 1.0
    assert rows[1]["speedup"] == pytest.approx(rows[0]["loop_time_s"] / rows[1]["loop_time_s"])
    assert all(r["nodes"] == 4242 for r in rows) and doc["size"] == "4242-node grid, one run each"
    m1 = next(line for line in out.splitlines() if "Model I" in line).split()
    assert float(m1[-3]) == round(rows[1]["speedup"], 2)  # the printed speed-up column


def test_switching_bench(tmp_path):
    out, doc = run_bench("bench_switching", ["--small", "--repeat", "1"], tmp_path)
    assert "where the loop time goes" in out
    rows = doc["figures"]
    assert [r["label"] for r in rows][:4] == ["all-PD", "Model I", "Model II", "Model III"]
    assert doc["size"] == "4242-node grid, 1 round"
    # The speed-up is all-PD's loop time over the row's (one run each here).
    for r in rows:
        assert r["speedup"] == pytest.approx(rows[0]["loop_time_s"] / r["loop_time_s"])
        assert "loop_phases_s" in r and r["loop_times_s"] == [r["loop_time_s"]] and r["rounds"] == 1
    assert all(r["best_loop_time_s"] == r["loop_time_s"] and r["speedup_best"] == r["speedup"] for r in rows)
    # The adaptive models start from 9 % PD and grow; the literal relative-displacement measure
    # switches far more of the plate (it sees the rigid rotation of the plate halves).
    assert rows[2]["pd_fraction_initial"] == pytest.approx(0.09, abs=0.01)
    assert rows[2]["pd_fraction_final"] > rows[2]["pd_fraction_initial"]
    assert rows[4]["pd_fraction_final"] > rows[2]["pd_fraction_final"] + 0.2


def test_kalthoff_winkler_bench(tmp_path):
    out, doc = run_bench("bench_kalthoff_winkler", ["--small", "--repeat", "1"], tmp_path)
    pd, same_dt, adaptive = doc["figures"]
    assert [r["label"] for r in (pd, same_dt, adaptive)] == [
        "all-PD",
        "all-PD, adaptive's dt",
        "adaptive, chi = 0.6",
    ]
    assert doc["size"] == "80,000 nodes, 1 round" and all(
        r["nodes"] == 80_000 for r in (pd, same_dt, adaptive)
    )
    # The second all-PD row runs at the adaptive run's step, the first at its own (larger) one.
    assert same_dt["dt_s"] == adaptive["dt_s"] < pd["dt_s"]
    assert adaptive["pd_fraction_initial"] == pytest.approx(0.052, abs=0.005)
    # One round: each speed-up is the ratio of the two rows' times.
    for ref in (pd, same_dt):
        x = adaptive["speedup"][ref["label"]]
        assert x["loop"] == pytest.approx(ref["loop_time_s"] / adaptive["loop_time_s"])
        assert x["wall"] == pytest.approx(ref["wall_time_s"] / adaptive["wall_time_s"])
        assert f"over {ref['label']:<22} loop {x['loop']:.2f}x, whole run {x['wall']:.2f}x" in out
    assert all(len(r["crack_angles_deg"]) == 2 for r in (pd, same_dt, adaptive))


def test_checkpoint_bench(tmp_path):
    out, doc = run_bench("bench_checkpoint", ["--small"], tmp_path)
    assert "raw state" in out and "write cost" in out
    fig = doc["figures"]
    assert fig["nodes"] == 4000 and fig["checkpoints_written"] == 5
    # The ratios are those of the byte counts, and the bench printed them.
    assert fig["size_ratio"] == pytest.approx(fig["checkpoint_bytes"] / fig["state_bytes"])
    assert f"= {fig['size_ratio']:.3f} x the raw state" in out
    # The bond arrays are most of the raw state, and a checkpoint stores only their entries that
    # changed: 0.20 of the raw state on this grid (0.10 on the 64,000-node one, whose node arrays
    # weigh less beside its bonds). Stored whole, they alone would make it 0.9 or more.
    assert fig["size_ratio"] < 0.25
    assert fig["full_size_ratio"] > 0.9


def test_lammps_side_by_side_bench(tmp_path):
    # Where LAMMPS is not installed the script runs the Peripoint side only; where it is, the
    # 4,000-particle variant takes a few seconds.
    out, doc = run_bench("bench_lammps", ["--dx", "1.0", "--no-install"], tmp_path)
    fig = doc["figures"]
    assert fig["peripoint"]["nodes"] == 4000 and fig["peripoint_matched"]["nodes"] == 4000
    assert fig["peripoint"]["walls_s"] == [round(fig["peripoint"]["wall_s"], 2)]
    if "lammps" in fig:
        assert fig["lammps"]["particles"] == 4000
        assert fig["ratio"] == pytest.approx(fig["lammps"]["wall_s"] / fig["peripoint"]["wall_s"])
        assert f"Peripoint is {fig['ratio']:.1f}x faster" in out
    else:
        assert "LAMMPS             not available" in out and "ratio" not in fig
    # The pip build runs where its virtual environment exists (--no-install never creates it).
    if "lammps_pip" in fig:
        assert fig["lammps_pip"]["particles"] == 4000 and fig["lammps_pip"]["version"]
        assert fig["ratio_pip"] == pytest.approx(fig["lammps_pip"]["wall_s"] / fig["peripoint"]["wall_s"])
    else:
        assert "LAMMPS (pip)       not available" in out and "ratio_pip" not in fig
    walls = [fig[k]["wall_s"] for k in ("lammps", "lammps_pip") if k in fig]
    if walls:
        assert fig["ratio_fastest_lammps"] == pytest.approx(min(walls) / fig["peripoint"]["wall_s"])


def test_lammps_3d_side_by_side_bench(tmp_path):
    # The 3D plate at 100 x 40 x 2 particles and delta = 2 dx (as many bonds as the 2D test's
    # 4,000 particles); without LAMMPS the Peripoint side only, and no LAMMPS branching time.
    # It writes bench_lammps_3d.json, which run_bench (one script, one file) does not know.
    before = committed("bench_lammps_3d")
    args = ["--3d", "--dx", "1.0", "--delta", "2.0", "--no-install", "--results", str(tmp_path)]
    r = subprocess.run(
        [sys.executable, str(BENCHES / "bench_lammps.py"), *args], capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stderr
    assert committed("bench_lammps_3d") == before
    doc = json.loads((tmp_path / "bench_lammps_3d.json").read_text())
    assert set(HEADER) <= doc.keys() and doc["bench"] == "bench_lammps_3d" and doc["full_size"] is False
    assert doc["command"] == shlex.join(["python", "benches/bench_lammps.py", *args])
    assert doc["size"] == "8,000 nodes, 1,840 steps, median of 1"
    out, fig = r.stdout, doc["figures"]
    assert f"results  {tmp_path / 'bench_lammps_3d.json'}" in out
    assert fig["grid"] == [100, 40, 2] and fig["thickness_mm"] == 2.0 and fig["damage_every_steps"] == 10
    pp = fig["peripoint"]
    assert pp["nodes"] == fig["peripoint_matched"]["nodes"] == 8000
    assert pp["walls_s"] == [round(pp["wall_s"], 2)] and "branching_time_us" in pp
    # The like-for-like run: the case with LAMMPS' bond set (none longer than delta).
    same = fig["peripoint_lammps_bonds"]
    assert same["nodes"] == pp["nodes"] and "branching_time_us" in same
    assert "Peripoint, LAMMPS' bonds" in out
    # Peripoint's 2D plane-stress run at the same dx and delta, and what the third dimension changes.
    two_d = fig["peripoint_2d"]
    assert two_d["nodes"] == 4000 and "what differs     3D: nu = 1/4" in out
    if pp["branching_x_mm"] is not None and two_d["branching_x_mm"] is not None:
        d = pp["branching_x_mm"] - two_d["branching_x_mm"]
        assert fig["difference_3d_minus_2d"]["branching_x_mm"] == pytest.approx(d)
    builds = [k for k in ("lammps", "lammps_pip") if k in fig]
    for k, ratio in (("lammps", "ratio"), ("lammps_pip", "ratio_pip")):
        if k in fig:
            assert fig[k]["particles"] == pp["nodes"]
            assert fig[ratio] == pytest.approx(fig[k]["wall_s"] / pp["wall_s"])
        else:
            assert ratio not in fig
    if not builds:
        assert "LAMMPS             not available" in out and "LAMMPS + damage    no run" in out
        assert "acceptance" not in fig and "lammps_damage_history" not in fig
        return
    assert fig["ratio_fastest_lammps"] == pytest.approx(min(fig[k]["wall_s"] for k in builds) / pp["wall_s"])
    # One more run of the faster build dumps the damage history; its dumps' cost is its wall
    # time over that build's plain run, and the acceptance compares Peripoint with it.
    h = fig["lammps_damage_history"]
    assert h["build"] == min(builds, key=lambda k: fig[k]["wall_s"]) and h["every_steps"] == 10
    assert h["particles"] == pp["nodes"] and "branching_time_us" in h
    assert h["dump_cost_s"] == pytest.approx(h["wall_s"] - fig[h["build"]]["wall_s"])
    acc = fig["acceptance"]
    if h["branching_x_mm"] is not None and same["branching_x_mm"] is not None:
        assert acc["branching_x_mm"] == pytest.approx(same["branching_x_mm"] - h["branching_x_mm"])
    if h["branching_x_mm"] is not None and pp["branching_x_mm"] is not None:
        d = pp["branching_x_mm"] - h["branching_x_mm"]
        assert fig["case_bonds_minus_lammps"]["branching_x_mm"] == pytest.approx(d)
    assert acc["met"] == (acc["x_met"] and acc["time_met"])
    assert f"issue 22 point 2 {'met' if acc['met'] else 'not met'}" in out


def test_performance_bench(tmp_path):
    out, doc = run_bench("bench_performance", ["--small"], tmp_path)
    assert "Scaling" in out and "G bond upd/s" in out
    fig = doc["figures"]
    rows = fig["benchmark"]
    assert [r["threads"] for r in rows] == [fig["cpus"], 1] and doc["threads"] == fig["cpus"]
    for r in rows:
        assert r["bond_updates_per_s"] == pytest.approx(r["directed_bonds"] * r["steps"] / r["loop_s"])
    s = fig["scaling"][0]
    assert s["nodes"] == 16000 and s["peak_memory_MiB"] > 0
    assert s["s_per_step_per_Mbond"] == pytest.approx(s["loop_s_per_step"] / (s["directed_bonds"] / 1e6))


def test_crack_analysis_bench(tmp_path):
    out, doc = run_bench("bench_crack", ["--repeat", "3"], tmp_path)
    fig = doc["figures"]
    assert fig["nodes"] == 64000 and fig["tips"] == 2 and fig["calls"] == 3
    assert "ms per call" in out and fig["fastest_s"] <= fig["median_s"]
    assert f"median {1e3 * fig['median_s']:.1f} ms" in out


def test_readme_headline_table_is_the_one_rendered_from_the_results_files():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert headline.START in text and headline.END in text
    assert headline.current(text) == headline.render(RESULTS), (
        "README.md's headline table differs from benches/results/*.json: run python benches/headline.py"
    )


def _doc(bench: str, figures, size: str = "s", full: bool = True) -> dict:
    return {
        "bench": bench,
        "command": f"python benches/{bench}.py",
        "commit": "0123456789abcdef",
        "dirty": False,
        "cpu": "Test CPU",
        "cpus": 2,
        "threads": 2,
        "date": "2026-01-02T03:04:05+00:00",
        "load_average": [2.5, 1.0, 0.5],
        "size": size,
        "full_size": full,
        "figures": figures,
    }


def test_mpi_bench(tmp_path):
    pytest.importorskip("mpi4py")
    out, doc = run_bench("bench_mpi", ["--small"], tmp_path)
    bodies = doc["figures"]["bodies"]
    assert [b["case"] for b in bodies] == [
        "examples/ha_bobaru_2010_coarse.toml",
        "examples/ha_bobaru_2010_3d_coarse.toml",
    ]
    for body, nodes in zip(bodies, (4000, 12000)):
        runs = body["runs"]
        assert [(r["ranks"], r["threads"]) for r in runs] == [(1, 2), (2, 1), (2, 2), (1, 1), (2, 1)]
        for r in runs[:3]:
            assert r["damage_as_one_process"] and r["nodes"] == nodes
        for r in runs:
            assert r["wall_s"] > r["setup_s"] + r["loop_s"] + r["output_s"] > 0 and r["max_rss_mb"] > 10
        # The runs on half the body hold about half the nodes and run the same steps.
        for r in runs[3:]:
            assert abs(r["nodes"] / nodes - 0.5) < 0.05 and r["steps"] == runs[0]["steps"]
        for r in (*runs[1:3], runs[4]):
            # Two parts of whole bands exchange one halo each way.
            assert r["messages_per_step"] == 2 and len(r["halo_nodes"]) == 2
            dim = 2 if nodes == 4000 else 3
            assert r["halo_bytes_per_step"] == 8 * dim * sum(r["halo_nodes"])
            assert len(r["compute_s"]) == len(r["exchange_s"]) == 2 and r["load_imbalance"] >= 1.0
        pr = body["projection"]
        assert pr["s_per_node_and_step"] > 0 and pr["fixed_s_per_step"] >= 0
        # The engine's cut into bands: 2 parts, the halo of the run itself; not 512 (a band
        # needs more nodes than a part of 512 would hold).
        assert pr["bands"][0]["halo_nodes"] == max(runs[1]["halo_nodes"])
        assert not pr["bands"][-1]["cut"] and "pair bands" in pr["bands"][-1]["why"]
        # Boxes: the halo of a box shrinks slower than its nodes, so its share of a step grows.
        shares = [r["exchange_share"] for r in pr["boxes"]]
        assert shares == sorted(shares) and [r["ranks"] for r in pr["boxes"]] == [2, 64, 512]
    assert "| 2 ranks x 1 thread |" in out and "| boxes (model) | 512 |" in out


def test_whole_process_bench(tmp_path):
    out, doc = run_bench("bench_whole_process", ["--small"], tmp_path)
    runs = doc["figures"]["runs"]
    assert [r["run"] for r in runs] == [
        "all-PD, 4242 nodes",
        "Model I, 4242 nodes",
        "Model II, 4242 nodes",
        "Model III, 4242 nodes",
    ]
    assert doc["size"] == "4 runs with their default outputs, median of 1 interleaved rounds"
    for r in runs:
        # The process holds the run's own setup, loop and outputs, and starts and ends around them.
        assert r["wall_s"] > r["setup_s"] + r["loop_s"] + r["output_s"] > 0
        assert r["nodes"] == 4242 and r["rounds"] == 1
        expected = None if r["run"].startswith("all-PD") else runs[0]["wall_s"] / r["wall_s"]
        assert r["faster_than_all_pd"] == (None if expected is None else pytest.approx(expected))
        assert f"| {r['run']} | {r['wall_s']:.2f} s |" in out
    # The seed's models branch near x = 70 mm (Ha & Bobaru's grid, 4242 nodes).
    assert all(abs(r["branching_x_m"] - 0.070) < 0.003 for r in runs)


def test_headline_renders_the_figures_of_the_files(tmp_path):
    """Each row's figures and command come from its results file, and a reduced size is said."""
    hb = {
        "nodes": 64000,
        "loop_s_median": 6.29,
        "process_wall_s_median": 8.25,
        "branching_x_m": 0.0684,
        "branching_time_s": 24.0e-6,
    }
    row = {"grid": "64,000-node grid", "nodes": 64000, "branching_x_m": 0.0689, "branching_time_s": 24.3e-6}
    sw = [
        {
            **row,
            "label": "all-PD",
            "pd_fraction_initial": 1.0,
            "pd_fraction_final": 1.0,
            "loop_time_s": 8.52,
            "speedup": 1.0,
        },
        {
            **row,
            "label": "Model II",
            "pd_fraction_initial": 0.09,
            "pd_fraction_final": 0.14,
            "loop_time_s": 1.8,
            "speedup": 4.24,
        },
    ]
    pp = {"wall_s": 4.17, "nodes": 64000}
    lm = {
        "cores": 2,
        "lammps_ranks": 2,
        "peripoint": pp,
        "peripoint_matched": {"wall_s": 3.05, "nodes": 64000},
        "lammps": {"wall_s": 41.64, "particles": 64000, "branching_x_mm": 66.9},
        "lammps_pip": {"wall_s": 33.36, "particles": 64000, "branching_x_mm": 66.9, "version": "22 Jul 2025"},
        "ratio_pip": 33.36 / 4.17,
        "ratio": 41.64 / 4.17,
        "ratio_matched_output": 41.64 / 3.05,
    }
    wait = {"nodes": 64000, "branching_x_m": 0.0689, "branching_time_s": 24.3e-6, "rounds": 5}
    wp = {
        "runs": [
            {**wait, "run": "main job", "wall_s": 7.4, "setup_s": 0.39, "loop_s": 5.3, "output_s": 1.25},
            {
                **wait,
                "run": "Model II",
                "wall_s": 4.0,
                "setup_s": 1.28,
                "loop_s": 1.24,
                "output_s": 1.17,
                "faster_than_all_pd": 1.85,
            },
        ]
    }
    for name, figures, size, full in (
        ("bench_ha_bobaru", hb, "64,000 nodes", True),
        ("bench_switching", sw, "64,000-node grid, 3 rounds", False),
        ("bench_lammps", lm, "64,000 nodes", True),
        ("bench_whole_process", wp, "7 runs", True),
    ):
        (tmp_path / f"{name}.json").write_text(json.dumps(_doc(name, figures, size, full)))
    table = headline.render(tmp_path)
    lines = table.splitlines()
    main = next(line for line in lines if line.startswith("| all-PD, as the main job"))
    assert "6.29 s | 8.25 s" in main and "x = 68.4 mm, t = 24.0 µs" in main
    assert main.endswith("`python benches/bench_ha_bobaru.py` |")
    m2 = next(line for line in lines if line.startswith("| Model II"))
    assert "9 → 14" in m2 and "1.8 s" in m2 and "4.24x faster than all-PD" in m2
    ref = next(line for line in lines if line.startswith("| all-PD, the reference"))
    assert "8.52 s" in ref and "the reference" in ref
    assert "x = 68.9 mm, t = 24.3 µs" in m2 and m2.endswith("`python benches/bench_switching.py` |")
    assert not any(line.startswith("| Model I:") or line.startswith("| Model III") for line in lines)
    lam = next(line for line in lines if line.startswith("| LAMMPS"))
    assert "41.6 s" in lam and "Peripoint 10.0x faster (4.17 s" in lam and "13.7x, 3.05 s" in lam
    pip = next(line for line in lines if line.startswith("| LAMMPS 22 Jul 2025 (pip"))
    assert "peri/pmb/omp on 2 OpenMP threads" in pip and "33.4 s" in pip and "Peripoint 8.0x faster" in pip
    assert (
        "- `bench_switching.json`: 64,000-node grid, 3 rounds, a reduced size; Test CPU, 2 threads" in table
    )
    assert "2 threads, load average 1.0 on 2 CPUs, commit 0123456789, 2026-01-02." in table
    waits = next(line for line in lines if line.startswith("| Model II | "))
    assert waits == "| Model II | 4 s | 1.28 s | 1.24 s | 1.17 s | 1.85 | x = 68.9 mm, t = 24.3 µs |"
    assert "| main job | 7.4 s | 0.39 s | 5.3 s | 1.25 s | – |" in table
    # Rewriting a README replaces only what lies between the markers.
    readme = f"intro\n{headline.START}\nold table\n{headline.END}\nrest\n"
    new = headline.replaced(readme, table)
    assert new == f"intro\n{headline.START}\n{table}\n{headline.END}\nrest\n"
    assert headline.current(new) == table


def test_3d_bench(tmp_path):
    out, doc = run_bench("bench_3d", ["--small"], tmp_path)
    f = doc["figures"]
    three, two, once = f["runs"]
    assert [r["nodes"] for r in (three, two, once)] == [8000, 4000, 8000]
    assert all(r["steps"] == 100 for r in f["runs"])
    # With y slowest in the node order (geometry::NODE_ORDER_3D) the 3D plates have enough pair
    # bands (pairs::MIN_BANDS), as the 2D plate has.
    assert [r["bond_evaluation"] for r in f["runs"]] == ["pairs", "pairs", "pairs"]
    # The ratios are those of the runs' figures; each run's figures are summary.json's.
    assert f["updates_per_thread_3d_over_2d"] == pytest.approx(
        three["updates_per_s_per_thread"] / two["updates_per_s_per_thread"]
    )
    assert f["bytes_per_bond_3d_over_2d"] == pytest.approx(three["bytes_per_bond"] / two["bytes_per_bond"])
    assert f["fine_peak_memory_GiB"] == pytest.approx(once["peak_memory_MiB"] / 1024)
    assert f["fine_within_memory_limit"] is (f["fine_peak_memory_GiB"] <= 8.0)
    for r in f["runs"]:
        assert r["wall_s"] > r["loop_s"] > 0 and 0 < r["bytes_per_bond"] < 32
        assert f"| {r['run']} | {r['nodes']:,} | {r['bonds']:,} | {r['wall_s']:.2f} s |" in out
    # A 3D body of delta = 2 dx holds fewer bonds per node than one of delta = 3 dx.
    assert once["bonds"] < three["bonds"]
    # The models against their all-PD reference: 20 steps, no crack yet; the PD share and the
    # speed-up are the runs' own figures.
    ref, model1, model2 = f["models"]
    assert [r["nodes"] for r in f["models"]] == [64000] * 3 and all(r["steps"] == 20 for r in f["models"])
    versus = f["models_against_all_pd"]
    assert versus["3D Model I"]["pd_fraction_final"] == pytest.approx(0.59)
    assert versus["3D Model II"]["pd_fraction_final"] == pytest.approx(model2["pd_fraction_final"])
    for label, r in (("3D Model I", model1), ("3D Model II", model2)):
        assert versus[label]["speed_up"] == pytest.approx(ref["wall_s"] / r["wall_s"])
        assert f"{label}: no branching in one of the two" in out


def test_headline_says_slower_where_a_model_is_slower_than_all_pd():
    assert headline._against_all_pd(2.5) == "2.50x faster than all-PD"
    assert headline._against_all_pd(0.8) == "1.25x slower than all-PD"
