"""The Kalthoff-Winkler plate (examples/kalthoff_winkler.toml and _adaptive.toml) at reduced size:
dx = 0.5 mm and delta = 1.5 mm (m = 3; 80,000 nodes) instead of 0.25 mm and 1 mm.

Why not coarser: at dx = 1 mm (delta = 3 mm) the crack band is 2 delta = 6 mm wide against the
15 mm of the angle window, and the angle wanders between 62 and 65 degrees with the time step
alone (safety factor 0.5 to 0.9), near the lower edge of the band tested below; dx = 1.25 mm
gives 53 degrees. At dx = 0.5 mm it lies between 67.5 and 70.0 degrees for those time steps,
and at full size (dx = 0.25 mm) at 72 (docs/benchmarks.md)."""

import math
import subprocess
import sys

import pytest

import peripoint
from conftest import EXAMPLES
from peripoint.case import load_case

REDUCED = {
    "discretization.spacing": 0.5e-3,
    "discretization.horizon": 1.5e-3,
    "output.vtu": False,
    "output.damage_png": False,
}
WINDOW_OUTER = 0.02  # m, the examples' crack_angle_window[1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The summaries of the all-PD and the adaptive example at the reduced size."""
    out = {}
    for name in ("kalthoff_winkler", "kalthoff_winkler_adaptive"):
        case = load_case(EXAMPLES / f"{name}.toml", **REDUCED)
        out[name] = peripoint.run(case, tmp_path_factory.mktemp(name), progress=False, quiet=True)
    # All-PD on the adaptive run's (FPM's) time step: the reference of the adaptive angle.
    dt = out["kalthoff_winkler_adaptive"]["dt_s"]
    case = load_case(EXAMPLES / "kalthoff_winkler.toml", **REDUCED, **{"time.dt": dt})
    out["all_pd_at_fpm_step"] = peripoint.run(
        case, tmp_path_factory.mktemp("pd_dt"), progress=False, quiet=True
    )
    return out


def angles(summary):
    """(lower, upper) notch's crack angle in degrees, counter-clockwise from the notch (+x)."""
    lower, upper = summary["crack_angles_deg"]
    print(f"{summary['case']}: crack angles {lower}, {upper} deg")
    return lower, upper


def test_the_cracks_leave_the_notch_tips_at_about_70_degrees_mirrored(runs):
    """The experiment's cracks leave the tips at about 70 degrees to the notches (Kalthoff 2000),
    away from the struck part: the lower crack turns clockwise, the upper counter-clockwise.
    The band 60 to 72 degrees is that of the peridynamic and experimental literature (issue 23);
    a model without the impact has no crack (no angle), a crack running on along the notch
    (the straight mode-I path) is at 0 degrees, one turning towards the struck part (inwards)
    has the wrong sign, and a crack along the struck edge's direction is at 90 degrees: all fail.
    Mirror images: the plate, its grid (400 rows of cell-centred nodes), the notches and the
    impact are symmetric about y = 100 mm, so the angles must be opposite; within 1.4 degrees,
    the angle one node spacing makes at the window's outer radius (atan(0.5 / 20)), a pair of
    cracks one node row apart at 20 mm still passes, and an asymmetric model does not."""
    lower, upper = angles(runs["kalthoff_winkler"])
    assert -72.0 <= lower <= -60.0
    assert 60.0 <= upper <= 72.0
    assert abs(lower + upper) <= math.degrees(math.atan(REDUCED["discretization.spacing"] / WINDOW_OUTER))


def test_the_adaptive_cracks_leave_at_the_all_pd_angle(runs):
    """Model II switching (chi = 0.6) from PD around the notch tips (and the struck edge between
    the notch mouths): each crack leaves its tip at the all-PD angle within 3 degrees (issue
    23), all-PD run on the same time step: the all-PD angle itself moves by 2.5 degrees (67.5 to
    70.0) with the time step alone at this size, and the coupled body runs at FPM's stable
    step, 0.73 of PD's (measured: all-PD on that step 70.4 degrees, the adaptive run 71.5). A
    coupling that holds the crack in the initial 20 x 20 mm blocks (switching that does not
    follow the crack) ends it at the blocks' edge 10 mm from the tip, deflected along it or
    stopped, and leaves no crack at the window's outer 20 mm. The run must also stay adaptive:
    it starts with 5 % PD and ends well below all-PD, without late switches (bonds that broke
    before their FPM end switched)."""
    pd = angles(runs["all_pd_at_fpm_step"])
    s = runs["kalthoff_winkler_adaptive"]
    adaptive = angles(s)
    for a, ref in zip(adaptive, pd):
        assert a is not None and abs(a - ref) <= 3.0, (a, ref)
    assert s["pd_fraction_initial"] == pytest.approx(0.052, abs=0.005)
    assert s["pd_fraction_final"] < 0.5
    assert s["switching"]["switched_nodes"] > 0 and s["switching"]["late_switches"] == 0


def test_a_bad_crack_angle_window_names_the_key(tmp_path):
    """One line naming the key and the fix, exit status 2 (the CLI's bad-input status)."""
    case, out = str(EXAMPLES / "kalthoff_winkler.toml"), str(tmp_path / "out")
    for value, says in (("[0.02,0.005]", "high > low"), ("[-0.001,0.02]", "0 <= r0 < r1")):
        command = ["run", case, "--out", out, "--set", f"output.crack_angle_window={value}"]
        p = subprocess.run([sys.executable, "-m", "peripoint.cli", *command], capture_output=True, text=True)
        assert p.returncode == 2
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "output.crack_angle_window" in lines[0] and says in lines[0], lines


def test_without_the_impact_no_angle_is_claimed(tmp_path):
    """The struck nodes held at rest (velocity 0) instead of moving at 32 m/s: nothing loads the
    plate, no crack grows, and each notch's angle is null (the angle test above then fails), its
    fit naming no nodes. At dx = 1 mm over 30 us: the question is only whether an angle is
    made up where there is no crack."""
    case = load_case(
        EXAMPLES / "kalthoff_winkler.toml",
        **{
            "discretization.spacing": 1e-3,
            "discretization.horizon": 3e-3,
            "time.end": 30e-6,
            "constraint.0.velocity": 0.0,
            "output.vtu": False,
            "output.damage_png": False,
        },
    )
    s = peripoint.run(case, tmp_path, progress=False, quiet=True)
    assert s["initiation_time_s"] is None
    assert s["crack_angles_deg"] == [None, None]
    assert [f["nodes"] for f in s["crack_angle_fits"]] == [None, None]
