"""Crack-path analysis of a 2D damage field: crack tips, branching point and branching time.

The solver only knows a damage value per node; the benchmark questions (where is the tip, did
the crack branch, where and when) need the damage field read as a crack *path*. This module does
that geometrically, on plain numpy arrays, fast enough to be called at every output step.

All lengths are in metres. ``positions`` is an ``(N, 2)`` array (extra columns, e.g. ``z``,
are ignored); node indices returned anywhere are indices into it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# Two nodes of the crack are connected when they are at most this many spacings apart: the
# diagonal of a 1.5-spacing square, so a crack with one missing column or row stays in one piece.
_LINK_RADIUS = 1.5 * np.sqrt(2.0)
# Within a column, a gap in n larger than this (in spacings) separates two crack bands; two bands
# of neighbouring columns are linked when the gap between their n intervals is at most this.
_BAND_GAP = 1.5


@dataclass
class CrackState:
    """The crack read from one damage field (see :func:`analyse`)."""

    tips: list[tuple[float, float]]  # crack tips (x, y), sorted by y descending
    branch_point: tuple[float, float] | None  # first fork with >= 2 long branches, or None
    crack_nodes: np.ndarray  # int indices of the nodes of the crack (largest component), sorted
    # int node indices of each long branch leaving ``branch_point`` (sorted by mean y
    # descending); empty when there is no branch point.
    branches: list[np.ndarray] = field(default_factory=list)
    direction: tuple[float, float] = (1.0, 0.0)  # unit growth direction used for the analysis


def _xy(positions) -> np.ndarray:
    pos = np.asarray(positions, dtype=float)
    return pos.reshape(len(pos), -1)[:, :2]


def segment_distance(points: np.ndarray, seg: Sequence[float]) -> np.ndarray:
    """Distance of each point to the segment ``(x0, y0, x1, y1)``."""
    a = np.array(seg[:2], dtype=float)
    ab = np.array(seg[2:4], dtype=float) - a
    ap = points - a
    # In units of the segment's length, so that the squares cannot overflow on any plate size.
    scale = float(np.hypot(*ab))
    if not scale > 0.0:
        return np.hypot(*ap.T)
    t = np.clip(ap @ (ab / scale) / scale, 0.0, 1.0)
    return np.hypot(*(ap - t[:, None] * ab).T)


def inside_polygon(points: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """Whether each point (x, y) lies inside the polygon of the (K, 2) ``outline`` (closed by
    its last edge), by the even-odd rule: a ray along +x from the point crosses the outline an
    odd number of times. An edge holds its lower end and not its upper one, so a ray through a
    vertex crosses once where the outline passes through it; points on the outline may fall
    either way, and an outline of no area holds no point."""
    pts = np.asarray(points, dtype=float)
    x, y = pts[:, 0], pts[:, 1]
    odd = np.zeros(len(pts), dtype=bool)
    for (ax, ay), (bx, by) in zip(outline, np.roll(outline, -1, axis=0)):
        if ay == by:
            continue  # parallel to the ray: never crossed
        spans = (ay > y) != (by > y)
        odd ^= spans & (x < ax + (y - ay) / (by - ay) * (bx - ax))
    return odd


def clear_of_notches(positions, spacing: float, notches, outlines=()) -> np.ndarray:
    """Bool mask of the nodes farther than one ``spacing`` from every notch segment and outside
    every polygon of ``outlines`` ((K, 2) arrays: 3D polygon notches seen along z, whose edges
    are among ``notches``). Computed once per run: the notch does not move."""
    pts = _xy(positions)
    mask = np.ones(len(pts), dtype=bool)
    for seg in notches:
        mask &= segment_distance(pts, seg) > spacing
    for outline in outlines:
        mask &= ~inside_polygon(pts, np.asarray(outline, dtype=float)[:, :2])
    return mask


def crack_nodes(positions, damage, threshold: float, spacing: float, notches, clear=None) -> np.ndarray:
    """Bool mask of the nodes that count as crack.

    A node counts when ``damage > threshold`` and it lies farther than one ``spacing`` from every
    notch segment ``(x0, y0, x1, y1)``: nodes along the notch faces are damaged from the start
    (their bonds cross the notch) and are not crack growth, while the crack continuing beyond a
    notch tip counts from about one spacing past the tip on.
    """
    mask = np.asarray(damage, dtype=float).reshape(-1) > threshold
    if clear is None:
        clear = clear_of_notches(positions, spacing, notches)
    return mask & clear


def _largest_component(points: np.ndarray, radius: float) -> np.ndarray:
    """Local indices of the largest set of points connected by links of length <= radius; of
    equally large sets, the one holding the lowest index.

    What scipy's cKDTree.query_pairs and csgraph.connected_components do (tests/test_crack.py
    holds the two to the same nodes), in numpy: scipy is about twice as fast per call, but
    importing those two modules takes a quarter of a second, several times what that saves over
    the 185 calls of the main job's run (benches/bench_commodity.py), and no run imports scipy
    otherwise.
    """
    n = len(points)
    if n <= 1:
        return np.arange(n)
    cells = _Cells(points, radius)
    # The own cell and the four "forward" neighbours: of two neighbouring cells exactly one is
    # forward of the other, so every pair of points is met once (within a cell, once per order).
    u, v = cells.pairs(np.arange(n), cells.forward)
    keep = (u < v) | (cells.key[u] != cells.key[v])
    u, v = _close(points, u[keep], v[keep], radius)
    parent = _components(np.arange(n), u, v)
    return np.flatnonzero(parent == np.bincount(parent).argmax())


class _Cells:
    """Grid hashing: with cells of size `radius`, every link joins two points of neighbouring
    cells. `pairs` lists the candidate pairs of the points asked about with the points hashed."""

    def __init__(self, points: np.ndarray, radius: float):
        cell = np.floor((points - points.min(axis=0)) / radius).astype(np.int64) + 1
        self.ny = ny = int(cell[:, 1].max()) + 2  # +1 margin on both sides: keys never wrap a row
        self.key = cell[:, 0] * ny + cell[:, 1]
        # The own cell and the four forward neighbours (see `_largest_component`), and all nine.
        self.forward = (0, 1, ny - 1, ny, ny + 1)
        self.around = (-ny - 1, -ny, -ny + 1, -1, 0, 1, ny - 1, ny, ny + 1)

    def pairs(self, query: np.ndarray, offsets, among: np.ndarray | None = None):
        """Candidate pairs (u, v): each point u of `query` with every point v of `among` (default:
        all) in the cells at `offsets` from its own; indices into the hashed points."""
        among = np.arange(len(self.key)) if among is None else among
        order = among[np.argsort(self.key[among], kind="stable")]
        skey = self.key[order]
        # Every (query point, offset) at once: the keys of the cells to look in.
        wanted = (self.key[query][:, None] + np.asarray(offsets)).ravel()
        lo = np.searchsorted(skey, wanted, "left")
        cnt = np.searchsorted(skey, wanted, "right") - lo
        src = np.repeat(np.repeat(query, len(offsets)), cnt)
        # Expand each [lo, lo + cnt) range of the sorted order into explicit candidate indices.
        dst = order[np.arange(len(src)) + np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)]
        return src, dst


def _close(points: np.ndarray, u: np.ndarray, v: np.ndarray, radius: float):
    """The candidate pairs no longer than `radius` (and a round-off slack)."""
    d = points[u] - points[v]
    close = np.einsum("ij,ij->i", d, d) <= radius * radius * (1.0 + 1e-9)
    return u[close], v[close]


def _components(parent: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Each point's component label, the lowest index in it, given links (u, v) and a forest
    `parent` to start from in which every tree is a component of the links already joined,
    its root the lowest index (np.arange: no links yet).

    Hooks roots onto smaller labels, then jumps pointers fully: a few vectorised rounds instead
    of a Python union-find over ~1e5 links."""
    while True:
        pu, pv = parent[u], parent[v]
        hook = pu != pv
        if not hook.any():
            return parent
        np.minimum.at(parent, np.maximum(pu, pv)[hook], np.minimum(pu, pv)[hook])
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped


class GrowingCrack:
    """The largest component (`_largest_component`) of the crack nodes of one run, sample after
    sample. Broken bonds stay broken, so the crack nodes of a sample hold those of the one
    before: their links and components are kept, and only the links of the nodes new to the
    crack are searched (the main job's run analyses its crack 150 times). A sample that lacks a
    node of the one before starts afresh, so the result is that of `_largest_component` on the
    sample's crack nodes whatever the damage does."""

    def __init__(self, positions, spacing: float):
        self.points = _xy(positions)
        self.radius = _LINK_RADIUS * spacing
        self.cells = _Cells(self.points, self.radius)
        self.inside = np.zeros(len(self.points), dtype=bool)
        self.count = 0  # nodes inside
        # Per node of the crack: its component's lowest node index.
        self.label = np.arange(len(self.points))

    def largest(self, mask: np.ndarray) -> np.ndarray:
        """Node indices (sorted) of the largest component of the crack nodes `mask`."""
        members = np.flatnonzero(mask)
        seen = self.inside[members]
        if np.count_nonzero(seen) != self.count:  # a node of the last sample is not in this one
            self.inside[:] = False
            self.label = np.arange(len(self.points))
            seen[:] = False
        new = members[~seen]
        self.inside[new] = True
        self.count = len(members)
        if len(new):
            u, v = self.cells.pairs(new, self.cells.around, members)
            u, v = _close(self.points, *_not_self(u, v), self.radius)
            # On the crack nodes' own numbering (their order in `members`), where the lowest
            # index of a component is its lowest node index.
            local = np.searchsorted(members, self.label[members])
            parent = _components(local, np.searchsorted(members, u), np.searchsorted(members, v))
            self.label[members] = members[parent]
        if len(members) <= 1:
            return members
        local = np.searchsorted(members, self.label[members])
        return members[local == np.bincount(local).argmax()]


def _not_self(u: np.ndarray, v: np.ndarray):
    keep = u != v
    return u[keep], v[keep]


def _growth_direction(notches) -> np.ndarray:
    """Unit vector along the first notch (first point to second), else +x."""
    if len(notches):
        x0, y0, x1, y1 = notches[0]
        d = np.array([x1 - x0, y1 - y0], dtype=float)
        if np.hypot(*d) > 0.0:
            return d / np.hypot(*d)
    return np.array([1.0, 0.0])


def _band_links(bcol, nmin, nmax, nmean, gap):
    """Step 4 of :func:`analyse`, vectorised: per band its tree parent (-1: none) and whether it
    links forward. Bands come sorted by (column, n), and a column's bands do not overlap, so
    the bands of a column that a band's [nmin - gap, nmax + gap] meets are one contiguous run:
    those whose nmax reaches its nmin - gap, up to the last whose nmin - gap reaches its nmax.
    A band links to the next column's run, or to the one after's if that is empty; a target's
    parent is its linker of the smallest (step, |nmean difference|), the lowest band on ties."""
    nb = len(bcol)
    parent = np.full(nb, -1)
    if nb == 0:
        return parent, np.zeros(0, dtype=bool)
    # One sorted key per band over all columns: the column, then n within a column (columns
    # are `span` apart, more than any n range plus the gaps).
    low = min(nmin.min(), nmax.min())
    span = (max(nmin.max(), nmax.max()) - low) + 4.0 * gap + 1.0
    key_max = bcol * span + (nmax - low)
    key_min = bcol * span + (nmin - low)
    # Both steps for every band at once; a band's step-2 links count where it has no step-1 link.
    a = np.tile(np.arange(nb), 2)
    step = np.repeat([1, 2], nb)
    target = bcol[a] + step
    # The run of target's bands: nmax[b] >= nmin[a] - gap and nmin[b] - gap <= nmax[a].
    lo = np.searchsorted(key_max, target * span + (nmin[a] - gap - low), "left")
    hi = np.searchsorted(key_min, target * span + (nmax[a] + gap - low), "right")
    first = np.searchsorted(bcol, target, "left")
    last = np.searchsorted(bcol, target, "right")
    lo, hi = np.maximum(lo, first), np.minimum(hi, last)
    count = np.maximum(hi - lo, 0)
    count[nb:][count[:nb] > 0] = 0
    has_fwd = (count[:nb] > 0) | (count[nb:] > 0)
    src = np.repeat(a, count)
    dst = np.repeat(lo - np.cumsum(count) + count, count) + np.arange(len(src))
    step = np.repeat(step, count)
    if len(src):
        dist = np.abs(nmean[src] - nmean[dst])
        order = np.lexsort((src, dist, step, dst))
        first_of = np.ones(len(order), dtype=bool)
        first_of[1:] = dst[order][1:] != dst[order][:-1]
        best = order[first_of]
        parent[dst[best]] = src[best]
    return parent, has_fwd


def analyse(
    positions,
    damage,
    threshold: float,
    spacing: float,
    notches,
    min_branch_length: float,
    clear=None,
    mask=None,
    component=None,
    branches: bool = True,
) -> CrackState:
    """Read crack tips and the branching point from a damage field.

    1. Crack nodes are :func:`crack_nodes`; only the largest connected component is kept (nodes
       linked within ``1.5*sqrt(2)*spacing``), which drops isolated damaged nodes.
    2. Coordinates are rotated into (s along, n across) the growth direction: the first notch,
       from its first point to its second, else +x. Nodes are binned into columns of width
       ``spacing`` along s.
    3. In each column the nodes, sorted by n, split into *bands* wherever consecutive n differ by
       more than ``1.5*spacing``: a band is one crack crossing the column.
    4. A band of column k is linked forward to each band of column k+1 whose [nmin, nmax] lies
       within ``1.5*spacing`` of its own (if none does, column k+2 is tried, so that one missing
       column does not cut a branch). Each band keeps as tree parent its closest linked band
       behind it, which makes the links a forest growing in +s.
    5. Leaves are bands with no forward link. A leaf's branch is walked back to the nearest fork
       at which it is *not* the sub-tree reaching farthest in s (forks where it is are short spurs
       off it), or to the start; its branch length is the s distance walked. The farthest node
       of each leaf band whose branch length >= ``min_branch_length`` is a tip; when none
       qualifies (one short crack) the farthest crack node is the only tip; no crack, no tip.
    6. The branch point is the leftmost fork band with at least two child sub-trees reaching
       >= ``min_branch_length`` beyond it in s, at (mean s, mean n) of that band's nodes.

    Assumes the crack advances monotonically along s (branch angles well below 90 degrees).
    ``clear`` is an optional precomputed :func:`clear_of_notches` mask, ``mask`` an optional
    precomputed :func:`crack_nodes` mask (the result depends on the damage through it alone),
    ``component`` the node indices of step 1's component when known (`GrowingCrack.largest` of
    the mask). ``branches=False`` leaves out step 6 (no branch point, no branches): the tips
    alone, as a run's crack-tip samples need them.
    """
    pts = _xy(positions)
    notches = list(notches)
    direction = _growth_direction(notches)
    if component is not None:
        idx = np.asarray(component)
    else:
        if mask is None:
            mask = crack_nodes(pts, damage, threshold, spacing, notches, clear)
        idx = np.flatnonzero(mask)
        idx = idx[_largest_component(pts[idx], _LINK_RADIUS * spacing)]
    state = CrackState([], None, np.sort(idx), [], (float(direction[0]), float(direction[1])))
    if len(idx) == 0:
        return state
    normal = np.array([-direction[1], direction[0]])
    s_all, n_all = pts[idx] @ direction, pts[idx] @ normal
    # rint, not floor: on a grid aligned with s the nodes then sit at column centres, far from
    # the bin edges where round-off would scatter one grid column over two.
    col_all = np.rint((s_all - s_all.min()) / spacing).astype(np.int64)

    # Bands: runs of nodes sorted by (column, n) without a gap.
    order = np.lexsort((n_all, col_all))
    col, n_sorted = col_all[order], n_all[order]
    gap = _BAND_GAP * spacing
    new = np.ones(len(order), dtype=bool)
    new[1:] = (col[1:] != col[:-1]) | (np.diff(n_sorted) > gap)
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(order)))
    bcol = col[starts]
    nmin, nmax = n_sorted[starts], n_sorted[starts + counts - 1]
    nmean = np.add.reduceat(n_sorted, starts) / counts
    nb = len(starts)
    parent, has_fwd = _band_links(bcol, nmin, nmax, nmean, gap)

    # Reach (farthest column of each sub-tree) and the child whose sub-tree reaches farthest.
    # Children always come after their parent in band order, so one backward sweep suffices
    # (on Python lists: indexing numpy arrays one element at a time costs several times more).
    parent_l, bcol_l = parent.tolist(), bcol.tolist()
    reach_l = list(bcol_l)
    best_l = [-1] * nb
    children: list[list[int]] = [[] for _ in range(nb)]
    for b in range(nb - 1, -1, -1):
        p = parent_l[b]
        if p >= 0:
            children[p].append(b)
            if best_l[p] < 0 or reach_l[b] > reach_l[best_l[p]]:
                best_l[p] = b
            if reach_l[b] > reach_l[p]:
                reach_l[p] = reach_l[b]

    tol = 1e-9 * spacing
    tips = []
    for leaf in np.flatnonzero(~has_fwd).tolist():
        cur = leaf
        while parent_l[cur] >= 0 and best_l[parent_l[cur]] == cur:
            cur = parent_l[cur]
        stop = parent_l[cur] if parent_l[cur] >= 0 else cur
        if (bcol_l[leaf] - bcol_l[stop]) * spacing >= min_branch_length - tol:
            members = order[starts[leaf] : starts[leaf] + counts[leaf]]
            far = members[s_all[members] >= s_all[members].max() - tol]
            tips.append(far[np.argmin(np.abs(n_all[far] - nmean[leaf]))])
    if not tips:
        tips = [int(np.argmax(s_all))]
    state.tips = sorted(((float(pts[idx[t], 0]), float(pts[idx[t], 1])) for t in tips), key=lambda p: -p[1])
    if not branches:
        return state

    reach = np.array(reach_l)
    band_of = np.empty(len(idx), dtype=np.int64)
    band_of[order] = np.cumsum(new) - 1
    smean = np.add.reduceat(s_all[order], starts) / counts
    min_cols = (min_branch_length - tol) / spacing
    # Forks: bands with at least two children whose sub-trees reach min_cols beyond them; the
    # first by (column, -n).
    child = np.flatnonzero(parent >= 0)
    long = child[reach[child] - bcol[parent[child]] >= min_cols]
    forks = np.flatnonzero(np.bincount(parent[long], minlength=nb) >= 2)
    for fork in forks[np.lexsort((-nmean[forks], bcol[forks]))][:1]:
        long_children = [c for c in children[fork] if reach[c] - bcol[fork] >= min_cols]
        xy = smean[fork] * direction + nmean[fork] * normal
        state.branch_point = (float(xy[0]), float(xy[1]))
        for c in long_children:
            subtree, stack = [], [c]
            while stack:
                b = stack.pop()
                subtree.append(b)
                stack.extend(children[b])
            state.branches.append(np.sort(idx[np.isin(band_of, subtree)]))
        state.branches.sort(key=lambda nodes: -pts[nodes, 1].mean())
    return state


def branching_time(
    positions, first_damage_time, state: CrackState, spacing: float, threshold_columns: int = 2
) -> float | None:
    """Time at which the second branch leaving the branch point was first seen.

    ``first_damage_time[i]`` is the first sample time node ``i`` counted as a crack node
    (``np.inf`` if never) and ``state`` is :func:`analyse` of the final field. For each branch in
    ``state.branches``, its birth time is the earliest ``first_damage_time`` among its nodes in its
    first ``threshold_columns`` columns past the fork; the result is the later of the two earliest
    births. None when there is no branch point (or that time is not finite).
    """
    if state.branch_point is None or len(state.branches) < 2:
        return None
    pts = _xy(positions)
    times = np.asarray(first_damage_time, dtype=float).reshape(-1)
    direction = np.asarray(state.direction, dtype=float)
    s_fork = float(np.asarray(state.branch_point) @ direction)
    births = []
    for nodes in state.branches:
        cols = np.rint((pts[nodes] @ direction - s_fork) / spacing)
        first = nodes[cols < cols.min() + threshold_columns]
        births.append(float(times[first].min()))
    second = sorted(births)[1]
    return second if np.isfinite(second) else None


@dataclass
class CrackAngle:
    """The direction of the crack grown from one notch tip (see :func:`crack_angle`)."""

    angle_deg: float  # signed, counter-clockwise from the notch direction to the crack, (-180, 180]
    nodes: int  # crack nodes the line was fitted to
    time_s: float | None  # when the crack reached the window's outer radius (None: not yet, or no times)


def crack_angle(
    positions, crack_mask, tip, direction, window, spacing: float, first_time=None
) -> CrackAngle | None:
    """The angle between a notch and the crack grown from its tip, read off the damage field.

    The crack nodes (``crack_mask``, e.g. :func:`crack_nodes`) at distances ``window = (r0, r1)``
    from ``tip`` are fitted with a line by total least squares (the principal axis of their
    scatter about its centroid), oriented away from the tip; the angle is measured from the notch
    ``direction`` (pointing towards the tip) to that line, counter-clockwise positive, so the
    cracks of two notches mirrored about a line parallel to them have opposite signs.
    ``r0`` leaves out the damage around the tip itself, where the notch's stress concentration
    breaks bonds in every direction; ``r1`` keeps the line to the crack's first stretch, before
    it curves, branches or meets other cracks.

    With ``first_time`` (per node, the time it first counted as crack, ``inf`` if never) the fit
    takes the crack grown first: the nodes of the window that were crack by the time the first of
    them reached the outer ring ``r >= r1 - 2 spacing`` (a connected crack crossing the circle
    meets it: crack nodes link within 1.5 sqrt(2) spacings). A second crack that leaves the same
    tip later (here: the waves reflected from the far edges) is left out. None when the window
    holds fewer than three crack nodes.
    """
    pts = _xy(positions)
    rel = pts - np.asarray(tip, dtype=float)
    r = np.hypot(rel[:, 0], rel[:, 1])
    r0, r1 = window
    sel = np.asarray(crack_mask, dtype=bool).reshape(-1) & (r >= r0) & (r <= r1)
    reached = None
    if first_time is not None and sel.any():
        times = np.asarray(first_time, dtype=float).reshape(-1)
        outer = sel & (r >= r1 - 2.0 * spacing)
        if outer.any():
            reached = float(times[outer].min())
            sel &= times <= reached
    if np.count_nonzero(sel) < 3:
        return None
    d = rel[sel]
    centred = d - d.mean(axis=0)
    axis = np.linalg.eigh(centred.T @ centred)[1][:, -1]  # eigenvalues ascending: the largest last
    if axis @ d.mean(axis=0) < 0.0:
        axis = -axis
    u = np.asarray(direction, dtype=float) / np.hypot(*direction)
    angle = np.degrees(np.arctan2(u[0] * axis[1] - u[1] * axis[0], u @ axis))
    return CrackAngle(float(angle), int(np.count_nonzero(sel)), reached)
