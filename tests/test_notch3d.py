"""Planar polygon notches of a 3D body ([[notch]] polygon): the bonds they cut, the FPM clouds
they bound, the crack analysis's view of them, a run from the command line, and the case
files that are refused."""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from peripoint import crack, provenance
from peripoint.case import validate
from peripoint.cli import main
from peripoint.model import build_engine

# A 10 x 5 x 3 mm box at dx = 0.5 mm (1200 nodes), pulled apart across y = 2.5 mm.
BOX = {
    "case": {"name": "box"},
    "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.005], "z": [0.0, 0.003]},
    "discretization": {"spacing": 0.5e-3, "horizon": 1.5e-3},
    "material": {"E": 65e9, "density": 2235.0, "G0": 204.0},
    "initial_velocity": [
        {"y": [0.0045, 0.005], "value": [0.0, 30.0, 0.0]},
        {"y": [0.0, 0.0005], "value": [0.0, -30.0, 0.0]},
    ],
    "time": {"dt": 5e-8, "steps": 40},
    "output": {"frames": 2},
}
# The family radius: bonds join the pairs closer than delta + dx / 2 (the partial-volume reach).
REACH = 1.5e-3 + 0.25e-3


def _case(base=BOX, **sections):
    raw = copy.deepcopy(base)
    raw.update(copy.deepcopy(sections))
    return validate(raw)


def _pairs(positions) -> np.ndarray:
    """Every pair of nodes closer than the family radius, (M, 2) (no pair lies at it exactly)."""
    return cKDTree(positions).query_pairs(REACH, output_type="ndarray")


@pytest.mark.parametrize("z", [None, [0.0, 1.0e-3]])
def test_a_rectangle_drawn_as_a_polygon_is_the_extruded_segment_bit_for_bit(z):
    """The notch x in [0, 5] mm on y = 2.5 mm through the thickness, and one stopping at z = 1 mm,
    as a segment with its z extent and as the polygon of the same rectangle (the crack tip
    last): the same bonds start broken, bonds through the tip line included (both surfaces are
    closed), and after 40 steps of the pulled box, with bonds breaking, the damage and the
    displacements are the same bits."""
    z0, z1 = z or (0.0, 0.003)
    segment = {"start": [0.0, 0.0025], "end": [0.005, 0.0025], **({"z": z} if z else {})}
    polygon = [[0.0, 0.0025, z0], [0.0, 0.0025, z1], [0.005, 0.0025, z1], [0.005, 0.0025, z0]]
    runs = []
    for notch in (segment, {"polygon": polygon}):
        engine, _, _ = build_engine(_case(notch=[notch]))
        initial = engine.broken_bonds
        engine.run(40)
        runs.append((initial, engine.broken_bonds, engine.damage(), engine.displacement()))
    (a0, a1, da, ua), (b0, b1, db, ub) = runs
    assert a0 == b0 > 0 and a1 == b1 > a0
    assert np.array_equal(da, db) and np.array_equal(ua, ub)


# A triangle embedded in a 10 x 10 x 6 mm box (4800 nodes) on the plane z = 3 mm, between two
# node layers; its vertices lie between node columns.
EMBEDDED = {
    **BOX,
    "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.01], "z": [0.0, 0.006]},
    "initial_velocity": [],
}
TRIANGLE = [[0.0025, 0.0025, 0.003], [0.0075, 0.0025, 0.003], [0.005, 0.0075, 0.003]]


def _in_triangle(xy: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Whether each point (x, y) lies in TRIANGLE (closed, `tol` [m] outside it still in): on
    the inner side of each edge's line."""
    v = np.array(TRIANGLE)[:, :2]
    inside = np.ones(len(xy), dtype=bool)
    for a, b in zip(v, np.roll(v, -1, axis=0)):
        d = b - a
        inward = np.array([-d[1], d[0]]) / np.hypot(*d)  # counter-clockwise: the left side
        inside &= (xy - a) @ inward >= -tol
    return inside


def _triangle_distance(xy: np.ndarray) -> np.ndarray:
    """Distance of each point (x, y) from TRIANGLE (0 inside)."""
    v = np.array(TRIANGLE)[:, :2]
    d = np.min([crack.segment_distance(xy, (*a, *b)) for a, b in zip(v, np.roll(v, -1, axis=0))], axis=0)
    return np.where(_in_triangle(xy), 0.0, d)


def test_an_embedded_triangle_cuts_the_bonds_across_its_inside_and_no_other():
    """The bonds that start broken are exactly the pairs within the family radius whose segment
    crosses z = 3 mm inside the closed triangle, counted pair by pair here. So every node of the
    two layers at the plane whose column lies inside the triangle starts damaged (its bond
    straight across is cut), while the nodes beside the triangle farther out than the family
    radius, and those farther than it from the plane, keep every bond; a node just beside an
    edge outside the triangle loses only its oblique bonds through the triangle, fewer than the
    node just inside."""
    engine, grid, _ = build_engine(_case(EMBEDDED, notch=[{"polygon": TRIANGLE}]))
    p = grid.positions
    i, j = _pairs(p).T
    assert engine.bonds == len(i)
    zi, zj = p[i, 2] - 0.003, p[j, 2] - 0.003
    straddle = zi * zj < 0
    t = zi[straddle] / (zi[straddle] - zj[straddle])
    crossing = p[i[straddle], :2] + t[:, None] * (p[j[straddle], :2] - p[i[straddle], :2])
    cut = _in_triangle(crossing, tol=1e-9 * np.hypot(0.005, 0.005))
    assert engine.broken_bonds == int(cut.sum()) > 0

    d = engine.damage()
    at_plane = np.abs(p[:, 2] - 0.003) < 0.5e-3
    inside = _in_triangle(p[:, :2])
    assert (at_plane & inside).sum() > 0 and (d[at_plane & inside] > 0).all()
    far = (_triangle_distance(p[:, :2]) > REACH) | (np.abs(p[:, 2] - 0.003) > REACH)
    assert d[far].max() == 0.0 and far.sum() > len(p) / 2
    # Beside the bottom edge y = 2.5 mm, at x = 5.25 mm, in the layer below the plane.
    column = at_plane & np.isclose(p[:, 0], 0.00525) & (p[:, 2] < 0.003)
    beside, within = column & np.isclose(p[:, 1], 0.00225), column & np.isclose(p[:, 1], 0.00275)
    assert 0.0 < d[beside].item() < d[within].item()


def test_a_coupled_3d_body_with_a_polygon_notch_builds_and_its_clouds_keep_to_their_side():
    """A coupled box, PD for x >= 4 mm, with a triangular notch on y = 2.5 mm from the left face
    into the PD zone: it builds and runs, and no FPM node's cloud (the columns of its rows in
    the static system) reaches across the triangle, where without the notch clouds do."""
    notch = {"polygon": [[0.0, 0.0025, 0.0], [0.007, 0.0025, 0.0], [0.0, 0.0025, 0.003]]}
    coupled = {
        "model": {"kind": "coupled"},
        "pd_zone": [{"x": [0.004, 0.01]}],
        "time": {"steps": 3},
    }

    def across(case) -> int:
        """The (FPM row node, column node) pairs of the static system whose segment crosses the
        triangle: z = 0 .. 3 mm (1 - x / 7 mm) on the plane y = 2.5 mm."""
        engine, grid, _ = build_engine(case)
        ptr, idx, _val, _ = engine.static_system()
        fpm = np.repeat(engine.node_kind() == 1, 3)
        rows = np.repeat(np.arange(len(ptr) - 1), np.diff(ptr.astype(np.int64)))
        keep = fpm[rows]
        a, b = grid.positions[rows[keep] // 3], grid.positions[idx[keep].astype(np.int64) // 3]
        ya, yb = a[:, 1] - 0.0025, b[:, 1] - 0.0025
        s = ya * yb < 0
        t = ya[s] / (ya[s] - yb[s])
        x, z = (a[s] + t[:, None] * (b[s] - a[s]))[:, [0, 2]].T
        return int((z <= 0.003 * (1 - x / 0.007)).sum()), engine

    plain, _ = across(_case(**coupled))
    crossing, engine = across(_case(notch=[notch], **coupled))
    assert plain > 0 and crossing == 0
    assert engine.broken_bonds > 0
    engine.run(3)
    assert np.isfinite(engine.displacement()).all()


def test_the_crack_analysis_sees_a_polygon_along_z():
    """A tilted polygon seen along z: its edges (the closing one last), its outline, and its tip
    segment from the mean of its vertices to its last vertex. The nodes over its outline are not
    clear (their damage is the notch's), those beyond a spacing from it are."""
    square = [[0.002, 0.001, 0.001], [0.006, 0.001, 0.002], [0.006, 0.004, 0.002], [0.002, 0.004, 0.001]]
    notch = _case(notch=[{"polygon": square}]).notch[0]
    assert notch.segments == []
    assert notch.trace[-1] == (0.002, 0.004, 0.002, 0.001) and len(notch.trace) == 4
    assert notch.outline == [v[:2] for v in square]
    assert notch.tip_segment == pytest.approx((0.004, 0.0025, 0.002, 0.004))
    xy = np.array([[0.004, 0.0025], [0.0059, 0.0039], [0.0075, 0.0025], [0.004, 0.0001]])
    clear = crack.clear_of_notches(xy, 5e-4, notch.trace, [notch.outline])
    assert clear.tolist() == [False, False, True, True]
    # Seen edge-on (a polygon in a plane x = const), the tip segment falls back to +x.
    upright = [[0.005, 0.001, 0.0], [0.005, 0.004, 0.0], [0.005, 0.0025, 0.003]]
    tip = _case(notch=[{"polygon": upright}]).notch[0].tip_segment
    assert tip[2:] == (0.005, 0.0025) and tip[1] == 0.0025 and tip[0] < 0.005


def test_peripoint_run_with_a_polygon_notch_writes_its_summary(tmp_path):
    """`peripoint run` end to end on the pulled box with a penny-like polygon (an octagon on a
    plane tilted about x) reaching the left face: exit status 0, and the summary reports the
    crack angle fit at the polygon's last vertex."""
    angles = np.radians(np.arange(8) * 45.0 + 22.5)
    octagon = [
        [0.001 + 0.0015 * np.cos(a), 0.0025 + 0.0005 * np.sin(a), 0.0015 + 0.001 * np.sin(a)] for a in angles
    ]
    octagon = [[round(c, 12) for c in v] for v in octagon]
    raw = copy.deepcopy(BOX)
    raw["notch"] = [{"polygon": octagon}]
    raw["output"] = {"frames": 2, "crack_angle_window": [1e-3, 2e-3]}
    case = tmp_path / "case.toml"
    case.write_text(provenance.dumps_toml(raw), encoding="utf-8")
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "peripoint.cli", "run", str(case), "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "complete" and summary["broken_bonds"] > 0
    assert summary["crack_angle_fits"][0]["tip_m"] == octagon[-1][:2]


TRIANGLE_IN_BOX = [[0.002, 0.001, 0.0015], [0.008, 0.001, 0.0015], [0.005, 0.004, 0.0015]]
HOSTILE = [
    (
        "not planar",
        {
            "polygon": [
                [0.002, 0.001, 0.0015],
                [0.008, 0.001, 0.0015],
                [0.008, 0.004, 0.0015],
                [0.002, 0.004, 0.0025],
            ]
        },
        BOX,
        "not planar: vertex",
    ),
    ("two vertices", {"polygon": TRIANGLE_IN_BOX[:2]}, BOX, "expected at least three vertices"),
    (
        "bow-tie",
        {
            "polygon": [
                [0.002, 0.001, 0.0015],
                [0.008, 0.004, 0.0015],
                [0.008, 0.001, 0.0015],
                [0.002, 0.004, 0.0015],
            ]
        },
        BOX,
        "its edges cross each other",
    ),
    (
        "in 2D",
        {"polygon": TRIANGLE_IN_BOX},
        {**BOX, "geometry": {"x": [0.0, 0.01], "y": [0.0, 0.005]}, "initial_velocity": []},
        "needs a 3D body",
    ),
    (
        "with start and end",
        {"polygon": TRIANGLE_IN_BOX, "start": [0.0, 0.0025], "end": [0.005, 0.0025]},
        BOX,
        "give either polygon or start and end, not both",
    ),
    ("with z", {"polygon": TRIANGLE_IN_BOX, "z": [0.0, 0.001]}, BOX, "remove z"),
    ("closed ring", {"polygon": [*TRIANGLE_IN_BOX, TRIANGLE_IN_BOX[0]]}, BOX, "vertices 3 and 0 coincide"),
    (
        "on one line",
        {"polygon": [[0.002, 0.001, 0.0015], [0.004, 0.002, 0.0015], [0.006, 0.003, 0.0015]]},
        BOX,
        "lie on one line",
    ),
    (
        "outside the box",
        {"polygon": [[0.02, 0.001, 0.0015], [0.03, 0.001, 0.0015], [0.025, 0.004, 0.0015]]},
        BOX,
        "lies outside the body's box",
    ),
    (
        "through a node layer",
        {"polygon": [[0.002, 0.001, 0.00125], [0.008, 0.001, 0.00125], [0.005, 0.004, 0.00125]]},
        BOX,
        "passes through node(s)",
    ),
]


@pytest.mark.parametrize("notch, base, says", [h[1:] for h in HOSTILE], ids=[h[0] for h in HOSTILE])
def test_a_bad_polygon_is_exit_status_2_and_one_line_naming_it(tmp_path, capsys, notch, base, says):
    """`peripoint run` on a case with a bad polygon: exit status 2 and one line on stderr that
    starts with the key, notch[0].polygon, and says what is wrong."""
    raw = copy.deepcopy(base)
    raw["notch"] = [notch]
    case = tmp_path / "case.toml"
    case.write_text(provenance.dumps_toml(raw), encoding="utf-8")
    code = main(["run", str(case), "--out", str(tmp_path / "out"), "--no-progress", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("peripoint: error: notch[0].polygon: "), err
    assert says in err, err
