"""A real signal to a real `peripoint run` process: the run finishes its step, writes a
checkpoint and the outputs so far (an openable series, complete CSV files), prints how to
resume and exits with 128 + the signal number; the resumed run ends as the straight one."""

import csv
import json
import shlex
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import meshio
import pytest

from conftest import EXAMPLES
from peripoint import checkpoint

CASE = EXAMPLES / "ha_bobaru_2010_coarse.toml"
DT = 5e-8  # the coarse case's time step
# 40,000 steps (minutes): the run is still going when the signal comes.
SETS = ["time.end=2e-3", "output.every=100", "output.checkpoint_every=200", "output.damage_png=false"]


def _cli(*args):
    return [sys.executable, "-m", "peripoint.cli", *args]


def _start(out):
    cmd = _cli("run", str(CASE), "--out", str(out), "--no-progress")
    for s in SETS:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hang = time.monotonic() + 300  # a guard against a hang, not a bound on the speed
    while not (out / checkpoint.FILE_NAME).exists():  # it is stepping
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < hang, "no checkpoint after 5 minutes"
        time.sleep(0.02)
    return proc


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_run_with_a_checkpoint_and_the_outputs_so_far(sig, tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    proc.send_signal(sig)
    # The timeout only guards against a hang; that the run stopped on the signal, not at its
    # end, is the exit status and the step of the checkpoint below.
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err
    name = signal.Signals(sig).name
    assert f"interrupted by {name} at step" in err

    ck = checkpoint.load(out / checkpoint.FILE_NAME)
    k = ck.step
    assert 200 <= k < 40_000
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["steps_done"] == k and s["steps"] == 40_000
    # The series so far opens: every frame in the .pvd, up to the last multiple of 100 steps.
    frames = [d.get("file") for d in ET.parse(out / "ha_bobaru_2010_coarse.pvd").getroot().iter("DataSet")]
    assert len(frames) == k // 100 + 1
    for f in frames:
        assert meshio.read(out / f).point_data["damage"].shape == (4000,)
    # The CSV files are complete up to step k: energy every 20 steps, tips every 10.
    assert [int(r["step"]) for r in _rows(out / "energy.csv")] == list(range(0, k + 1, 20))
    tip_times = sorted({float(r["time_s"]) for r in _rows(out / "crack_tip.csv")})
    assert abs(tip_times[-1] - (k // 10) * 10 * DT) < 1e-12
    assert len(_rows(out / "pd_fraction.csv")) == k // 10 + 1
    assert f"interrupted by {name} at step {k}" in (out / "run.log").read_text()

    # How to resume: the same case and overrides with --restart.
    line = next(x for x in err.splitlines() if x.startswith("resume with: "))
    resume = shlex.split(line[len("resume with: ") :])
    assert resume[:3] == ["peripoint", "run", str(CASE)] and resume[-2:] == ["--restart", str(ck.path)]
    if sig == signal.SIGTERM:
        return

    # Resume, but end 150 steps after the interruption, and compare with a straight run of
    # that length.
    end = f"time.end={(k + 150) * DT!r}"
    resume = [end if a == "time.end=2e-3" else a for a in resume[1:]]
    r = subprocess.run(_cli(*resume), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    straight = tmp_path / "straight"
    sets = [end if a == "time.end=2e-3" else a for a in SETS]
    cmd = _cli("run", str(CASE), "--out", str(straight), "--no-progress")
    r = subprocess.run(
        cmd + [x for s in sets for x in ("--set", s)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    for f in ("energy.csv", "crack_tip.csv", "pd_fraction.csv", "ha_bobaru_2010_coarse.pvd"):
        assert (out / f).read_bytes() == (straight / f).read_bytes(), f
    frames = [d.get("file") for d in ET.parse(out / "ha_bobaru_2010_coarse.pvd").getroot().iter("DataSet")]
    last = frames[-1]
    assert (out / last).read_bytes() == (straight / last).read_bytes()
    done = json.loads((out / "summary.json").read_text())
    assert done["status"] == "complete" and done["steps_done"] == k + 150 and done["restarts"][0]["step"] == k
