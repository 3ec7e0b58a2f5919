"""Checkpoints and restarts: a run continued from a checkpoint gives the files of the
uninterrupted run; damaged or foreign checkpoints, full disks and occupied output folders are
clear errors; every output folder says where its results came from."""

import csv
import errno
import json
import math
import os
import signal
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
import zipfile

import meshio
import numpy as np
import pytest

import peripoint
from conftest import EXAMPLES
from peripoint import checkpoint, provenance
from peripoint.case import load_case, validate
from peripoint.checkpoint import CheckpointError
from peripoint.output import OutputError, OutputFolderInUse

# Keys of summary.json that describe the sessions (times, checkpoints) rather than the physics.
TIMINGS = {
    "setup_time_s",
    "loop_time_s",
    "loop_phases_s",
    "setup_phases_s",
    "output_time_s",
    "checkpoint_time_s",
    "wall_time_s",
    "bond_updates_per_s",
    "peak_memory_MiB",
    "checkpoint_file",
    "checkpoints_written",
    "restarts",
}

# (example, overrides, total steps, step of the restart): PD with crack branching, a fixed
# PD-FPM partition (Model I: the crack runs in the PD zone, the traction solve of the massless
# FPM edge nodes), adaptive switching (nodes switch both before and after the restart), FPM
# alone, a 2D body of another shape and a 3D PD body.
CASES = {
    "pd": ("ha_bobaru_2010_coarse.toml", {"time.dt": 5e-8}, 600, 337),
    "model1": ("ha_bobaru_2010_model1.toml", {"time.dt": 5e-8}, 600, 291),
    "switching": ("ha_bobaru_2010_model2.toml", {"time.dt": 5e-8}, 600, 413),
    "fpm": ("fpm_plate_dynamic.toml", {"time.dt": 1.5e-7}, 120, 51),
    # A body of another shape: the plate with a hole, cracking from the hole's sides (the
    # clipped grid's volumes and positions go into the checkpoint and come back).
    "shape": ("plate_with_hole_pd.toml", {"time.dt": 8e-8}, 600, 337),
    # The 3D plate at dx = 1 mm, delta = 3 mm (8,000 nodes): PD in 3D with crack growth.
    "pd3d": (
        "ha_bobaru_2010_3d_coarse.toml",
        {"time.dt": 5e-8, "discretization.spacing": 1e-3, "discretization.horizon": 3e-3},
        600,
        337,
    ),
    # 3D adaptive switching at dx = 1 mm, delta = 3 mm, 3 mm thick (12,000 nodes): face nodes
    # leave the iterative traction solve as they switch, from step 270 on, before and after
    # the restart.
    "switching3d": (
        "ha_bobaru_2010_3d_model2.toml",
        {
            "time.dt": 5e-8,
            "geometry.z": [0.0, 0.003],
            "discretization.spacing": 1e-3,
            "discretization.horizon": 3e-3,
        },
        400,
        311,
    ),
}


def _case(name, steps, **extra):
    example, overrides, _, _ = CASES[name]
    sets = {
        **overrides,
        "output.every": 20,
        "output.checkpoint_every": 100,
        "output.damage_png": False,
        **extra,
    }
    return load_case(EXAMPLES / example, **{"time.end": steps * sets["time.dt"], **sets})


def _physics(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMINGS}


def _frames(out, name):
    return [
        (d.get("timestep"), d.get("file")) for d in ET.parse(out / f"{name}.pvd").getroot().iter("DataSet")
    ]


def _interrupt_at(monkeypatch, step: int):
    """Make the next run see a SIGINT once its engine has reached `step` (engine calls of one
    step after the first), as if Ctrl-C had come then."""
    engines = []
    build = peripoint.runner.build_engine

    def build_and_keep(case):
        engine, grid, derived = build(case)
        engines.append(engine)
        return engine, grid, derived

    class SigintAt:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            monkeypatch.undo()

        @property
        def signum(self):
            return signal.SIGINT if engines and engines[-1].step >= step else None

    monkeypatch.setattr(peripoint.runner, "build_engine", build_and_keep)
    monkeypatch.setattr(peripoint.runner, "_SignalFlag", SigintAt)
    monkeypatch.setattr(peripoint.runner, "CHUNK_SECONDS", 1e-12)


def _same_results(a, b, name, ignore=()):
    """The output files of two runs (the CSV files, the series and every frame) and the physics
    of their summaries, bit for bit; `ignore`: summary keys that may differ."""
    for f in ("energy.csv", "crack_tip.csv", "pd_fraction.csv"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    frames = _frames(a, name)
    assert _frames(b, name) == frames
    for _, f in frames:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    skip = dict.fromkeys(ignore)
    assert {**_physics(sa), **skip} == {**_physics(sb), **skip}


@pytest.mark.parametrize("name", CASES)
def test_a_restart_gives_the_results_of_the_uninterrupted_run(name, tmp_path, monkeypatch):
    """Interrupted at step k (no output event there), restarted from the checkpoint written
    then: energy.csv, crack_tip.csv, pd_fraction.csv, every .vtu frame and the physics of
    summary.json equal those of the straight run (same bonds broken, same damage, same fields
    bit for bit)."""
    _, _, steps, k = CASES[name]
    straight, split = tmp_path / "straight", tmp_path / "split"
    s_straight = peripoint.run(_case(name, steps), straight, progress=False)
    _interrupt_at(monkeypatch, k)
    with pytest.raises(peripoint.checkpoint.RunInterrupted) as e:
        peripoint.run(_case(name, steps), split, progress=False)
    assert e.value.step == k and e.value.exit_status == 130
    first = json.loads((split / "summary.json").read_text())
    assert first["status"] == "interrupted" and first["steps_done"] == k
    assert checkpoint.load(split / "checkpoint.npz").step == k
    s_split = peripoint.run(_case(name, steps), split, progress=False, restart=split / "checkpoint.npz")
    assert s_split["restarts"][0]["step"] == k and s_split["status"] == "complete"

    _same_results(straight, split, s_straight["case"])
    assert len(_frames(straight, s_straight["case"])) == steps // 20 + 1
    assert _physics(s_split) == _physics(s_straight)
    if name != "fpm":
        assert s_straight["broken_bonds"] > (100 if name == "switching" else 1000)
    if name.startswith("switching"):
        assert s_straight["switching"]["switched_nodes"] > 50
        assert 0 < first["switching"]["switched_nodes"] < s_straight["switching"]["switched_nodes"]


@pytest.mark.parametrize("name, first_steps", [("pd", 300), ("switching", 500), ("pd3d", 300)])
def test_a_run_extended_on_other_threads_gives_the_straight_run(name, first_steps, tmp_path):
    """A complete run of 300 (500) steps on one thread, extended to 600 steps from its last
    checkpoint with run.threads = 3 and a later time.end: the files and the summary's physics of
    600 steps straight on two threads. The thread count changes nothing (each node's bonds are
    summed in a fixed order), and the end of a run is not part of its state."""
    straight, split = tmp_path / "straight", tmp_path / "split"
    s = peripoint.run(_case(name, 600, **{"run.threads": 2}), straight, progress=False)
    first = peripoint.run(_case(name, first_steps, **{"run.threads": 1}), split, progress=False)
    assert first["status"] == "complete" and first["steps_done"] == first_steps and first["threads"] == 1
    again = peripoint.run(
        _case(name, 600, **{"run.threads": 3}), split, progress=False, restart=split / "checkpoint.npz"
    )
    assert again["restarts"][0]["step"] == first_steps and again["threads"] == 3
    assert again["steps_done"] == 600
    _same_results(straight, split, s["case"], ignore=("threads",))
    if name == "switching":
        assert 0 < first["switching"]["switched_nodes"] < s["switching"]["switched_nodes"]


def test_a_restart_into_another_folder_continues_the_series(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    peripoint.run(_case("pd", 100), a, progress=False)
    s = peripoint.run(_case("pd", 200), b, progress=False, restart=a / "checkpoint.npz")
    assert s["steps_done"] == 200
    frames = _frames(b, s["case"])
    assert [f for _, f in frames[:6]] == [f"../a/ha_bobaru_2010_coarse_{i:04d}.vtu" for i in range(6)]
    assert [f for _, f in frames[6:]] == [f"ha_bobaru_2010_coarse_{i:04d}.vtu" for i in range(6, 11)]
    for _, f in frames:
        assert meshio.read(b / f).points.shape == (4000, 3)
    with open(b / "energy.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == list(range(0, 201, 20))


def test_the_checkpoint_file_holds_the_complete_state_in_a_versioned_format(tmp_path):
    case = _case("switching", 420)
    peripoint.run(case, tmp_path, progress=False)
    path = tmp_path / "checkpoint.npz"
    with np.load(path, allow_pickle=False) as z:
        m = {k: z[k] for k in z.files}
    assert str(m["format"]) == "peripoint-checkpoint" and int(m["format_version"]) == 1
    meta = json.loads(str(m["meta"]))
    assert meta["peripoint_version"] == provenance.version() and meta["step"] == 420
    assert validate(tomllib.loads(str(m["case"]))).data == case.data
    n = 4242
    assert m["positions"].shape == (n, 2)
    for key in ("displacement", "velocity", "acceleration"):
        assert m[f"engine.{key}"].shape == (n, 2)
    assert m["engine.pd_node"].dtype == bool and 0 < m["engine.pd_node"].mean() < 1
    assert int(m["engine.step"]) == 420 and math.isclose(float(m["engine.time"]), 420 * 5e-8)
    assert m["engine.switch_counts"][0] > 0
    # The bond arrays as the entries changed since the fresh body (broken bonds, switched lanes).
    assert 0 < m["engine.bond_weight.index"].size < int(m["engine.bond_weight.size"])
    assert m["runner.energy_history"].shape == (22, 6)
    assert m["runner.first_damage_time"].shape == (n,)
    assert list(m["runner.frame_files"])[-1] == "ha_bobaru_2010_model2_0021.vtu"
    # The state restored from it is the engine's state at step 420, bit for bit.
    engine, _, _ = peripoint.build_engine(case)
    engine.run(420)
    want = engine.state()
    got = checkpoint.load(path).engine_state(peripoint.build_engine(case)[0].state())
    for key, value in want.items():
        if isinstance(value, list):
            assert all(np.array_equal(a, b) for a, b in zip(got[key], value)), key
        else:
            assert np.array_equal(got[key], value), key
    assert not list(tmp_path.glob("*.tmp"))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("short")
    peripoint.run(_case("pd", 100), out, progress=False)
    return out, (out / "checkpoint.npz").read_bytes()


@pytest.mark.parametrize("keep", [0, 10, 100, 0.5, -200, -1])
def test_a_truncated_checkpoint_is_a_clear_error(keep, short_run, tmp_path):
    _, data = short_run
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(data[: int(len(data) * keep) if isinstance(keep, float) else keep])
    with pytest.raises(CheckpointError, match=r"checkpoint .*checkpoint.npz: not a readable") as e:
        peripoint.run(_case("pd", 200), tmp_path / "out", progress=False, restart=path)
    assert "\n" not in str(e.value)


def test_a_damaged_byte_is_caught_by_the_zip_checksum(short_run, tmp_path):
    out, data = short_run
    info = zipfile.ZipFile(out / "checkpoint.npz").getinfo("engine.displacement.npy")
    damaged = bytearray(data)
    damaged[info.header_offset + 1000] ^= 0x40  # inside the displacement values
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(bytes(damaged))
    with pytest.raises(CheckpointError, match=r"truncated or damaged.*CRC"):
        checkpoint.load(path)


def test_a_checkpoint_that_is_missing_or_not_one_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        checkpoint.load(tmp_path / "nothing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(CheckpointError, match="format mark"):
        checkpoint.load(tmp_path / "other.npz")


def test_the_cli_reports_a_bad_checkpoint_on_one_line(short_run, tmp_path):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(short_run[1][:1000])
    cmd = [sys.executable, "-m", "peripoint.cli", "run", str(EXAMPLES / "ha_bobaru_2010_coarse.toml")]
    r = subprocess.run(
        [*cmd, "--restart", str(path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "checkpoint" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "steps,override,key",
    [
        (200, {"time.dt": 4e-8}, "time.dt"),
        (200, {"material.G0": 100.0}, "material.G0"),
        (200, {"notch.0.end": [0.04, 0.02]}, "notch"),
        (50, {}, "time.end"),  # the checkpoint is at step 100
    ],
)
def test_a_checkpoint_of_another_case_is_refused_naming_the_key(steps, override, key, short_run, tmp_path):
    out, _ = short_run
    with pytest.raises(CheckpointError) as e:
        peripoint.run(
            _case("pd", steps, **override), tmp_path, progress=False, restart=out / "checkpoint.npz"
        )
    assert str(e.value).startswith(key), str(e.value)


def test_a_checkpoint_from_a_body_built_differently_is_refused(short_run, tmp_path):
    """A build that sets the bonds up in another order would continue from wrong bonds: the
    checksum of the fresh body's bond arrays catches it."""
    ck = checkpoint.load(short_run[0] / "checkpoint.npz")
    fresh = peripoint.build_engine(_case("pd", 200))[0].state()
    fresh["bond_weight"] = fresh["bond_weight"][::-1].copy()
    with pytest.raises(CheckpointError, match="sets up the bonds"):
        ck.engine_state(fresh)


def test_a_full_disk_ends_the_run_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    """The second checkpoint write fails half way (ENOSPC): the run stops with one clear line
    naming the file and the last good checkpoint, which still loads; no temporary file stays."""
    real = np.savez
    calls = []

    def savez(f, **members):
        calls.append(1)
        if len(calls) == 2:
            f.write(b"PK\x03\x04 half a checkpoint")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "checkpoint.npz.tmp"))
        real(f, **members)

    monkeypatch.setattr(checkpoint.np, "savez", savez)
    with pytest.raises(OutputError) as e:
        peripoint.run(_case("pd", 300), tmp_path, progress=False)
    msg = str(e.value)
    assert "No space left on device" in msg and "ENOSPC" in msg and "\n" not in msg
    assert "last good checkpoint" in msg and "(step 100)" in msg and "--restart" in msg
    assert checkpoint.load(tmp_path / "checkpoint.npz").step == 100
    assert not list(tmp_path.glob("*.tmp"))
    assert "stopped" in (tmp_path / "run.log").read_text()


def test_an_unwritable_output_folder_is_a_clear_error(tmp_path, monkeypatch):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    if os.access(out, os.W_OK):  # root writes anyway: the writer refuses instead

        def refuse(path, *a, **k):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))

        monkeypatch.setattr(peripoint.runner.provenance, "RunLog", refuse)
    try:
        with pytest.raises(OutputError, match=r"cannot write .*ro.*Permission denied") as e:
            peripoint.run(_case("pd", 100), out, progress=False)
        assert "\n" not in str(e.value)
    finally:
        out.chmod(0o700)


def test_a_folder_holding_another_run_is_not_overwritten(tmp_path):
    peripoint.run(_case("pd", 100, **{"output.every": 10}), tmp_path, progress=False)
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(
        OutputFolderInUse, match=r"summary\.json.*case 'ha_bobaru_2010_coarse', complete.*--overwrite"
    ):
        peripoint.run(_case("pd", 100), tmp_path, progress=False)
    s = peripoint.run(_case("pd", 100), tmp_path, progress=False, overwrite=True)
    assert s["status"] == "complete"
    # The old series (11 frames) is gone, the new one (6 frames) is there; other files stay.
    assert len(list(tmp_path.glob("*.vtu"))) == 6 and (tmp_path / "notes.txt").read_text() == "mine"
    assert (tmp_path / "run.log").read_text().count("== peripoint run") == 1


def test_the_cli_refuses_an_occupied_folder_and_restarts_into_the_checkpoint_folder(tmp_path):
    base = [sys.executable, "-m", "peripoint.cli", "run", str(EXAMPLES / "ha_bobaru_2010_coarse.toml")]
    sets = [
        "--set",
        "time.end=5e-6",
        "--set",
        "output.checkpoint_every=50",
        "--set",
        "output.damage_png=false",
    ]
    out = tmp_path / "o"
    assert subprocess.run([*base, "--out", str(out), *sets], capture_output=True).returncode == 0
    r = subprocess.run([*base, "--out", str(out), *sets], capture_output=True, text=True)
    assert r.returncode == 2 and "--overwrite" in r.stderr and r.stderr.count("\n") == 1
    assert (
        subprocess.run([*base, "--out", str(out), *sets, "--overwrite"], capture_output=True).returncode == 0
    )
    longer = [s.replace("time.end=5e-6", "time.end=1e-5") for s in sets]
    r = subprocess.run(
        [*base, *longer, "--restart", str(out / "checkpoint.npz")], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert str(out) in r.stdout  # the checkpoint's folder is the default output folder
    s = json.loads((out / "summary.json").read_text())
    assert s["steps_done"] == 200 and s["restarts"][0]["step"] == 100
    # --overwrite started the log afresh; the restart appended its block.
    assert (out / "run.log").read_text().count("== peripoint run") == 2


def test_every_output_folder_says_where_its_results_came_from(tmp_path):
    case = _case("pd", 100)
    s = peripoint.run(case, tmp_path, progress=False)
    text = (tmp_path / "case.resolved.toml").read_text()
    resolved = tomllib.loads(text)
    d = resolved.pop("derived")
    assert validate(resolved).data == case.data  # every default filled in
    assert d["critical_stretch"] == s["critical_stretch"] and d["micromodulus_N_per_m6"] > 0
    assert d["dt_s"] == 5e-8 and d["nodes"] == 4000 and d["bonds"] == s["bonds"] and d["steps"] == 100
    assert resolved["output"]["frames"] == 46 and resolved["fpm"]["cloud_size"] == 13  # defaults
    log = (tmp_path / "run.log").read_text()
    assert f"peripoint {provenance.version()}" in log
    commit = provenance.git_commit()
    assert commit is None or commit.split()[0] in log
    assert f"{s['threads']} threads" in log and "host " in log and "command: " in log
    assert "checkpoint at step 100" in log and "finished" in log and "loop " in log


def test_a_static_run_writes_its_provenance_and_cannot_restart(tmp_path):
    case = load_case(EXAMPLES / "fpm_cantilever_static.toml", **{"output.damage_png": False})
    peripoint.run(case, tmp_path / "s")
    assert "[derived]" in (tmp_path / "s" / "case.resolved.toml").read_text()
    assert "finished" in (tmp_path / "s" / "run.log").read_text()
    with pytest.raises(peripoint.CaseError, match=r"run\.kind"):
        peripoint.run(case, tmp_path / "t", restart=tmp_path / "whatever.npz")


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_the_resolved_case_reads_back_as_the_same_case(example):
    case = load_case(EXAMPLES / example)
    assert validate(tomllib.loads(provenance.case_toml(case))).data == case.data


def test_the_toml_writer_round_trips_awkward_values():
    data = {
        "s": 'quote " backslash \\ tab \t newline \n del \x7f unicode µ 😀',
        "f": [0.1, 1e-300, 5e-324, 1.7976931348623157e308, -0.0, math.inf, -math.inf],
        "i": [0, -(2**63), 2**63 - 1],
        "b": [True, False],
        "nested": [[1.0, 2.0], [3.0, 4.0]],
        "empty": [],
        "odd key": 1,
        "t": {"x": 1, "sub": {"y": "z"}},
        "arr": [{"a": 1}, {"a": 2, "inner": [{"q": 1}]}],
        "none": None,
    }
    back = tomllib.loads(provenance.dumps_toml(data))
    del data["none"]
    assert back == data
    assert math.isnan(tomllib.loads(provenance.dumps_toml({"n": math.nan}))["n"])


def test_the_engine_hands_over_exactly_the_bond_entries_that_changed():
    """`bond_changes` compares only rows whose intact byte or active lanes changed: on an
    adaptive run with breaks and switches it must find exactly the entries a full comparison
    of the arrays finds."""
    case = load_case(EXAMPLES / "ha_bobaru_2010_model2.toml", **{"output.vtu": False})
    engine, _, _ = peripoint.build_engine(case)
    fresh = engine.state()
    reference = checkpoint.Reference(engine, fresh)
    engine.run(700)
    now = engine.state()
    changes = reference.changes()
    for k in checkpoint.BOND_ARRAYS:
        full = np.flatnonzero(now[k] != fresh[k])
        assert full.size > 1000, k
        idx, val = changes[k]
        assert np.array_equal(idx.astype(np.int64), full) and np.array_equal(val, now[k][full]), k
    assert engine.switch_counts()[0] > 0 and engine.broken_bonds > 0
    assert engine.state(False)["bond_weight"].size == 0


@pytest.mark.parametrize("keep_reference", [True, False])
def test_a_checkpoint_in_pieces_reads_back_as_the_single_file(tmp_path, keep_reference):
    """A checkpoint in a piece per rank (`checkpoint.encode_piece`, written by a run over MPI
    ranks) reads back (`load`) into the engine state of the single file of the same state:
    every node array, bond entry and scalar the same, whether the pieces carry the changed bond
    entries (a run that checkpoints) or their shares of the bond arrays (an interrupted one)."""
    from peripoint.model import build_engine

    case = load_case(EXAMPLES / "ha_bobaru_2010_coarse.toml", **{"time.dt": 5e-8})
    engine, grid, _ = build_engine(case)
    fresh = engine.state()
    reference = checkpoint.Reference(engine, fresh) if keep_reference else None
    engine.run(400)
    assert engine.broken_bonds > 100
    state = engine.state(not keep_reference)
    text, meta = provenance.case_toml(case), {"case_name": case.name}
    one = tmp_path / "one" / checkpoint.FILE_NAME
    one.parent.mkdir()
    checkpoint.save(one, checkpoint.encode(state, reference, {}, text, grid.positions, meta))
    parts = engine.split(3, 0)
    names = [checkpoint.piece_name(400, r, 3) for r in range(3)]
    folder = tmp_path / "pieces"
    folder.mkdir()
    for r, (lo, hi, _, _) in enumerate(parts):
        # Each rank sums the external work over its own nodes: here rank 0 holds it all.
        mine = {**state, "external_work": state["external_work"] if r == 0 else 0.0}
        piece = checkpoint.encode_piece(
            mine, reference, r, 3, (lo, hi), engine.bond_entries_of(lo, hi), engine.prescribed_nodes()
        )
        checkpoint.save(folder / names[r], piece)
    main = checkpoint.encode(state, reference, {}, text, grid.positions, meta, names)
    checkpoint.save(folder / checkpoint.FILE_NAME, main)
    a = checkpoint.load(one).engine_state(fresh)
    b = checkpoint.load(folder / checkpoint.FILE_NAME).engine_state(fresh)
    assert set(b) == set(a) | {"parts.nodes", "external_work.parts"}
    for k, v in a.items():
        if isinstance(v, list):
            assert len(v) == len(b[k]) and all(np.array_equal(x, y) for x, y in zip(v, b[k])), k
        else:
            assert np.array_equal(v, b[k]), k
    assert [tuple(p) for p in b["parts.nodes"]] == [(lo, hi) for lo, hi, _, _ in parts]
    # A damaged piece is refused, naming it and the rank that wrote it.
    (folder / names[1]).write_bytes((folder / names[1]).read_bytes()[:-100])
    with pytest.raises(CheckpointError, match=r"rank1of3.*piece 1 of the 3.*written by rank 1"):
        checkpoint.load(folder / checkpoint.FILE_NAME)
