"""Crack-path analysis on synthetic damage fields (no solver involved)."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from peripoint.crack import (
    _LINK_RADIUS,
    CrackState,
    GrowingCrack,
    _largest_component,
    analyse,
    branching_time,
    crack_angle,
    crack_nodes,
)

DX = 0.5e-3
NOTCH = (0.0, 0.02, 0.05, 0.02)
TIP = np.array([0.05, 0.02])
FORK = np.array([0.068, 0.02])
ANGLE = np.radians(27.0)
END_X = 0.094
THRESHOLD = 0.6
MIN_BRANCH = 2e-3


def grid(nx=200, ny=80, dx=DX):
    """Cell-centred nodes of a nx*dx by ny*dx plate."""
    x, y = np.meshgrid((np.arange(nx) + 0.5) * dx, (np.arange(ny) + 0.5) * dx, indexing="ij")
    return np.column_stack([x.ravel(), y.ravel()])


def seg_dist(pts, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip((pts - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(pts - a - t[:, None] * ab, axis=1)


def paint(pts, damage, a, b, half_width=0.6 * DX):
    """Fully damage the nodes within half_width of segment ab (two rows for an axis-aligned one)."""
    damage[seg_dist(pts, a, b) < half_width] = 1.0


def notch_faces(pts):
    """phi = 0.45 on the two rows next to the notch: damaged from the start, not crack."""
    damage = np.zeros(len(pts))
    damage[(pts[:, 0] < NOTCH[2]) & (np.abs(pts[:, 1] - NOTCH[1]) < DX)] = 0.45
    return damage


def branch_ends():
    dy = (END_X - FORK[0]) * np.tan(ANGLE)
    return np.array([END_X, FORK[1] + dy]), np.array([END_X, FORK[1] - dy])


def branched_field(pts):
    damage = notch_faces(pts)
    paint(pts, damage, TIP, FORK)
    for end in branch_ends():
        paint(pts, damage, FORK, end)
    return damage


def run(pts, damage, notches=(NOTCH,), min_branch=MIN_BRANCH):
    return analyse(pts, damage, THRESHOLD, DX, list(notches), min_branch)


def test_notch_faces_are_not_crack():
    pts = grid()
    damage = notch_faces(pts)
    assert not crack_nodes(pts, damage, 0.4, DX, [NOTCH]).any()
    state = run(pts, damage)
    assert isinstance(state, CrackState)
    assert state.tips == [] and state.branch_point is None and len(state.crack_nodes) == 0


def test_crack_nodes_excludes_notch_but_counts_beyond_tip():
    pts = grid()
    damage = np.ones(len(pts))
    mask = crack_nodes(pts, damage, 0.5, DX, [NOTCH])
    near = seg_dist(pts, NOTCH[:2], NOTCH[2:]) <= DX
    assert not mask[near].any() and mask[~near].all()
    # Along the crack line, the first counted node is about one spacing past the tip.
    on_line = mask & (np.abs(pts[:, 1] - 0.02) < 0.6 * DX)
    assert np.isclose(pts[on_line, 0].min(), 0.05 + 1.5 * DX)
    assert crack_nodes(pts, damage, 0.5, DX, []).all()


def test_straight_crack_has_one_tip():
    pts = grid()
    damage = notch_faces(pts)
    paint(pts, damage, TIP, (0.07, 0.02))
    state = run(pts, damage)
    assert len(state.tips) == 1
    x, y = state.tips[0]
    assert abs(x - 0.07) <= DX and abs(y - 0.02) <= DX
    assert state.branch_point is None and state.branches == []
    assert branching_time(pts, np.zeros(len(pts)), state, DX) is None


def test_short_crack_reports_farthest_node():
    pts = grid()
    damage = notch_faces(pts)
    paint(pts, damage, TIP, (0.0515, 0.02))
    state = run(pts, damage)
    assert len(state.tips) == 1 and abs(state.tips[0][0] - 0.0515) <= DX


def check_branched(state, fork=FORK, ends=None):
    ends = branch_ends() if ends is None else ends
    assert len(state.tips) == 2
    for tip, end in zip(state.tips, ends):  # upper first
        assert np.linalg.norm(np.subtract(tip, end)) <= 2 * DX
    bx, by = state.branch_point
    assert abs(bx - fork[0]) <= 2e-3 and abs(by - fork[1]) <= 1e-3
    assert len(state.branches) == 2


def test_symmetric_branching():
    pts = grid()
    state = run(pts, branched_field(pts))
    check_branched(state)
    upper, lower = state.branches
    assert pts[upper, 1].min() > 0.02 and pts[lower, 1].max() < 0.02
    assert not np.intersect1d(upper, lower).size


def test_micro_branch_and_noise_are_ignored():
    pts = grid()
    damage = branched_field(pts)
    # A 1.5 mm dead-end spur off the trunk, and one off the upper branch 2 mm before its tip.
    paint(pts, damage, (0.060, 0.0203), (0.0612, 0.0212))
    upper_end = branch_ends()[0]
    on_upper = FORK + (upper_end - FORK) * (0.090 - FORK[0]) / (END_X - FORK[0])
    paint(pts, damage, on_upper, on_upper + np.array([1.1e-3, -0.9e-3]))
    # Isolated damaged nodes far from the crack.
    rng = np.random.default_rng(1)
    far = np.flatnonzero((pts[:, 0] < 0.03) & (pts[:, 1] < 0.01))
    damage[rng.choice(far, 6, replace=False)] = 1.0
    check_branched(run(pts, damage))
    # The spurs do form real side branches: counted as tips once short branches are accepted.
    assert len(run(pts, damage, min_branch=0.2e-3).tips) == 4


def path_times(pts, damage, speed=1000.0, upper_delay=0.0, lower_delay=0.0):
    """first_damage_time: arc length from the notch tip / speed, each branch with its own delay."""
    t = np.full(len(pts), np.inf)
    hit = damage >= THRESHOLD
    trunk = FORK[0] - TIP[0]
    upper_end, lower_end = branch_ends()
    pieces = [
        (TIP, FORK, 0.0, 0.0),
        (FORK, upper_end, trunk, upper_delay),
        (FORK, lower_end, trunk, lower_delay),
    ]
    best = np.full(len(pts), np.inf)
    for a, b, start, delay in pieces:
        d = seg_dist(pts, a, b)
        along = np.clip((pts - a) @ (b - a) / np.linalg.norm(b - a), 0.0, None)
        closer = hit & (d < best)
        best[closer] = d[closer]
        t[closer] = (start + along[closer]) / speed + delay
    return t


@pytest.mark.parametrize("upper_delay, lower_delay", [(0.0, 20e-6), (20e-6, 0.0), (0.0, 0.0)])
def test_branching_time(upper_delay, lower_delay):
    pts = grid()
    damage = branched_field(pts)
    state = run(pts, damage)
    t = path_times(pts, damage, upper_delay=upper_delay, lower_delay=lower_delay)
    result = branching_time(pts, t, state, DX)
    # The fork is found within ~2 mm of 0.068, so the second branch shows up about
    # 18 us (trunk at 1 mm/us) + up to 3 us + the delay.
    expected = (FORK[0] - TIP[0]) / 1000.0 + max(upper_delay, lower_delay)
    assert expected <= result <= expected + 3e-6
    # One branch never seen: no finite branching time.
    t[state.branches[1]] = np.inf
    assert branching_time(pts, t, state, DX) is None


def test_vertical_notch_grows_along_y():
    # Mirror the benchmark across y = x: plate 0.04 wide, 0.1 high, notch (0.02, 0)-(0.02, 0.05).
    pts = grid(nx=80, ny=200)
    swapped = pts[:, ::-1]
    damage = branched_field(swapped)
    state = run(pts, damage, notches=[(0.02, 0.0, 0.02, 0.05)])
    assert state.direction == pytest.approx((0.0, 1.0))
    ends = branch_ends()
    assert len(state.tips) == 2
    tips = sorted(state.tips)  # by x: the left one is the mirror of the lower branch
    for tip, end in zip(tips, ends[::-1]):
        assert np.linalg.norm(np.subtract(tip, end[::-1])) <= 2 * DX
    bx, by = state.branch_point
    assert abs(by - FORK[0]) <= 2e-3 and abs(bx - FORK[1]) <= 1e-3
    assert all(state.tips[i][1] >= state.tips[i + 1][1] for i in range(len(state.tips) - 1))


def test_a_wide_damage_zone_on_the_main_job_grid_gives_two_tips():
    """64,000 nodes, ~5,000 crack nodes (a damage zone 16 spacings wide): still one trunk and two
    branch tips at the painted ends. (Its time per call is a figure of benches/bench_crack.py.)"""
    dx = DX / 2
    pts = grid(nx=400, ny=160, dx=dx)
    damage = np.zeros(len(pts))
    for end in branch_ends():
        paint(pts, damage, TIP, FORK, half_width=8 * dx)
        paint(pts, damage, FORK, end, half_width=8 * dx)
    state = analyse(pts, damage, THRESHOLD, dx, [NOTCH], MIN_BRANCH)
    assert len(state.crack_nodes) > 4000 and len(state.tips) == 2
    for tip, end in zip(state.tips, branch_ends()):  # upper first; within the band's half-width
        assert np.linalg.norm(np.subtract(tip, end)) <= 8 * dx + dx, (tip, end)


def scipy_largest_component(points, radius):
    """What crack._largest_component computes, with scipy: links of length <= radius (and the
    same round-off slack), connected components, the largest; of equally large ones, the one
    holding the lowest index."""
    n = len(points)
    if n <= 1:
        return np.arange(n)
    pairs = cKDTree(points).query_pairs(radius * (1.0 + 5e-10), output_type="ndarray")
    links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(links, directed=False)
    size = np.bincount(label)
    return np.flatnonzero(label == label[np.argmax(size[label])])


@pytest.mark.parametrize("seed", range(6))
def test_the_largest_component_is_the_one_scipy_finds(seed):
    """The hand-written components (kept: scipy.spatial and scipy.sparse.csgraph would add their
    import time to every run, see benches/bench_commodity.py) against scipy's, on scattered
    points, on grid nodes with holes (links of exactly one and two spacings), and with ties."""
    rng = np.random.default_rng(seed)
    radius = 1.5 * np.sqrt(2.0) * DX
    scattered = rng.uniform(0.0, 40 * DX, size=(400, 2))
    nodes = grid(nx=30, ny=20)
    holes = nodes[rng.random(len(nodes)) < 0.45]
    for pts in (scattered, holes, holes[::-1]):
        assert np.array_equal(_largest_component(pts, radius), scipy_largest_component(pts, radius))
    # Two equally large clusters: the one holding the lowest index wins, in either order.
    a, b = grid(nx=3, ny=3), grid(nx=3, ny=3) + 0.01
    for first, second in ((a, b), (b, a)):
        pts = np.vstack([first, second])[rng.permutation(18)]
        got = _largest_component(pts, radius)
        assert np.array_equal(got, scipy_largest_component(pts, radius))
        assert 0 in got and len(got) == 9


@pytest.mark.parametrize("seed", range(4))
def test_a_growing_crack_has_the_largest_component_of_each_sample(seed):
    """GrowingCrack keeps the components of the nodes seen before and links only the new ones:
    each sample's largest component is the one found from scratch, on grid nodes and on
    scattered points, also after a sample that lost nodes (started afresh) and with ties."""
    rng = np.random.default_rng(seed)
    radius = _LINK_RADIUS * DX
    for pts in (grid(nx=30, ny=20), rng.uniform(0.0, 40 * DX, size=(500, 2))):
        growing = GrowingCrack(pts, DX)
        mask = np.zeros(len(pts), dtype=bool)
        for sample in range(30):
            mask = mask | (rng.random(len(pts)) < 0.02 * (sample % 3))
            if sample == 20:
                mask = mask & (rng.random(len(pts)) < 0.8)
            expected = np.flatnonzero(mask)[_largest_component(pts[mask], radius)]
            assert np.array_equal(growing.largest(mask), expected)
    # Two equally large clusters joining the crack one after the other: the lower index wins.
    pts = np.vstack([grid(nx=3, ny=3) + 0.01, grid(nx=3, ny=3)])
    growing = GrowingCrack(pts, DX)
    later = np.arange(18) < 9
    assert np.array_equal(growing.largest(~later), np.arange(9, 18))
    assert np.array_equal(growing.largest(np.ones(18, dtype=bool)), np.arange(9))


def test_the_tips_of_a_sample_are_those_of_the_full_analysis():
    """A crack-tip sample (the component given, no branches) reads the tips the whole analysis
    reads."""
    pts = grid()
    damage = branched_field(pts)
    full = run(pts, damage)
    mask = crack_nodes(pts, damage, THRESHOLD, DX, [NOTCH])
    component = GrowingCrack(pts, DX).largest(mask)
    sample = analyse(
        pts, damage, THRESHOLD, DX, [NOTCH], MIN_BRANCH, mask=mask, component=component, branches=False
    )
    assert sample.tips == full.tips and len(full.tips) == 2
    assert np.array_equal(sample.crack_nodes, full.crack_nodes)
    assert sample.branch_point is None and sample.branches == [] and full.branch_point is not None


# --- the angle of the crack grown from a notch tip (crack_angle) ---------------------------------
KW_TIP = np.array([0.05, 0.0625])  # a notch along +x ending here, on a 100 x 125 mm plate
WINDOW = (0.005, 0.02)


def crack_from_tip(pts, angle_deg, length=0.03, half_width=1.2 * DX):
    """A straight crack band (three to four nodes wide) leaving KW_TIP at `angle_deg` from +x,
    a damaged blob around the tip (damage in every direction, as the tip's stress concentration
    gives), and the notch faces: the damage field and its crack-node mask."""
    a = np.radians(angle_deg)
    damage = np.zeros(len(pts))
    paint(pts, damage, KW_TIP, KW_TIP + length * np.array([np.cos(a), np.sin(a)]), half_width)
    damage[np.hypot(*(pts - KW_TIP).T) < 2.5e-3] = 1.0
    notch = (0.0, KW_TIP[1], KW_TIP[0], KW_TIP[1])
    return damage, crack_nodes(pts, damage, THRESHOLD, DX, [notch])


@pytest.mark.parametrize("angle", [0.0, 35.0, 68.0, -68.0, 110.0, -150.0])
def test_the_crack_angle_of_a_straight_crack_is_its_direction(angle):
    """A straight band at a known angle to the notch: the fitted line is the band's axis, to
    within the lattice's rendering of the band (the nodes within 1.2 spacings of the line, whose
    centroid-axis wobbles by well under a degree over a 15 mm window of 30 spacings), whatever
    the quadrant; the sign is counter-clockwise from the notch direction."""
    pts = grid(200, 250)
    _, mask = crack_from_tip(pts, angle)
    fit = crack_angle(pts, mask, KW_TIP, (1.0, 0.0), WINDOW, DX)
    assert fit.angle_deg == pytest.approx(angle, abs=0.5)
    # The band is at least two nodes wide along the window's 15 mm.
    assert fit.time_s is None and fit.nodes >= 2 * (WINDOW[1] - WINDOW[0]) / DX


def test_the_crack_angle_is_measured_from_the_notch_direction():
    """The same crack, notches along +y and along -x: the angle is the one between the notch
    and the crack, not the crack's angle to the x axis."""
    pts = grid(200, 250)
    _, mask = crack_from_tip(pts, 68.0)
    assert crack_angle(pts, mask, KW_TIP, (0.0, 2.0), WINDOW, DX).angle_deg == pytest.approx(-22.0, abs=0.5)
    assert crack_angle(pts, mask, KW_TIP, (-1.0, 0.0), WINDOW, DX).angle_deg == pytest.approx(-112.0, abs=0.5)


def test_a_later_crack_from_the_same_tip_is_left_out():
    """Two cracks leave the tip, the first at +68 degrees at 1000 m/s from t = 0, the second at
    -40 degrees from t = 30 us (a crack the reflected waves start later): with the times the
    nodes first cracked, the fit takes the crack that reached the window's outer radius first,
    as it stood then; without them it fits the union of both, which is neither crack."""
    pts = grid(200, 250)
    _, mask_first = crack_from_tip(pts, 68.0)
    _, mask_second = crack_from_tip(pts, -40.0)
    r = np.hypot(*(pts - KW_TIP).T)
    times = np.where(mask_first, r / 1000.0, np.inf)
    times = np.minimum(times, np.where(mask_second & ~mask_first, 30e-6 + r / 1000.0, np.inf))
    mask = mask_first | mask_second
    fit = crack_angle(pts, mask, KW_TIP, (1.0, 0.0), WINDOW, DX, times)
    assert fit.angle_deg == pytest.approx(68.0, abs=0.5)
    # The crack reaches r1 - 2 spacings = 19 mm at 19 us.
    assert fit.time_s == pytest.approx((WINDOW[1] - 2 * DX) / 1000.0, abs=DX / 1000.0)
    blind = crack_angle(pts, mask, KW_TIP, (1.0, 0.0), WINDOW, DX)
    assert abs(blind.angle_deg - 68.0) > 10.0 and abs(blind.angle_deg + 40.0) > 10.0


def test_a_crack_that_has_not_reached_the_window_yet_is_fitted_as_it_stands():
    pts = grid(200, 250)
    _, mask = crack_from_tip(pts, -68.0, length=0.012)
    r = np.hypot(*(pts - KW_TIP).T)
    fit = crack_angle(pts, mask, KW_TIP, (1.0, 0.0), WINDOW, DX, np.where(mask, r / 1000.0, np.inf))
    assert fit.angle_deg == pytest.approx(-68.0, abs=1.0) and fit.time_s is None


def test_no_crack_in_the_window_gives_no_angle():
    """The tip blob alone (a notch that did not run): nothing beyond r0, no angle."""
    pts = grid(200, 250)
    damage = np.zeros(len(pts))
    damage[np.hypot(*(pts - KW_TIP).T) < 2.5e-3] = 1.0
    assert crack_angle(pts, damage > THRESHOLD, KW_TIP, (1.0, 0.0), WINDOW, DX) is None
