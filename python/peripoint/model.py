"""From a validated `Case` to an engine body: the node grid, regions, loads, notches and the
derived constants (c, s0, delta, dt, steps)."""

from __future__ import annotations

import math
import os

import numpy as np

from . import _core
from .case import Case
from .crack import segment_distance
from .errors import CaseError, PeripointError

EDGE_AXIS = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}

# Rough memory per node, per directed bond and per FPM cloud member during setup and the run
# (the 64,000-node benchmark peaks at about 2.3 kB per node with 67 directed bonds each).
NODE_BYTES, BOND_BYTES, CLOUD_BYTES = 512, 64, 256
MAX_CELL_RATIO = 1000
MAX_STEPS = 10**10


def memory_budget() -> int:
    """Bytes a body may take: the machine's physical memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def check_size(key: str, counts, family: int = 0, cloud: int = 0):
    """Refuse a body that cannot fit in memory (a mistyped spacing or horizon asks for billions
    of nodes or bonds) before anything is allocated."""
    nodes = counts[0] * counts[1]
    need = nodes * (NODE_BYTES + BOND_BYTES * family + CLOUD_BYTES * cloud)
    if nodes >= 2**32 or need > memory_budget():
        what = f"{counts[0]} x {counts[1]} = {nodes:.3g} nodes" + (
            f" with up to {family} bonds each" if family else ""
        )
        raise CaseError(
            f"{key}: the body would have {what}, about {need / 2**30:.3g} GiB, more than the "
            f"{memory_budget() / 2**30:.3g} GiB of memory here; use a coarser spacing, a smaller "
            "horizon or a smaller plate"
        )


class Grid:
    """Node positions, volumes and spacing of the case's regular grid."""

    def __init__(self, case: Case):
        g, dz = case["geometry"], case["discretization"]
        lo = [g["x"][0], g["y"][0]]
        hi = [g["x"][1], g["y"][1]]
        if dz["nodes"] is not None:
            counts = dz["nodes"]
            key = "discretization.nodes"
        else:
            h = dz["spacing"]
            extra = 1 if dz["centring"] == "vertex" else 0
            key = "discretization.spacing"
            cells = [(hi[d] - lo[d]) / h for d in range(2)]
            if not all(math.isfinite(c) and c < 2**32 for c in cells):
                raise CaseError(
                    f"{key}: {h} m gives {cells[0]:.3g} x {cells[1]:.3g} cells on the plate "
                    f"x = {g['x']}, y = {g['y']} m; use a coarser spacing or a smaller plate"
                )
            counts = [round(c) + extra for c in cells]
            for d, axis in enumerate("xy"):
                cells = counts[d] - extra
                if cells < 1 or abs(cells * h - (hi[d] - lo[d])) > 1e-6 * h:
                    raise CaseError(
                        f"discretization.spacing: {h} m does not divide the {axis} extent "
                        f"{hi[d] - lo[d]} m into whole cells; pick a divisor or give nodes = [nx, ny]"
                    )
        check_size(key, counts)
        try:
            pos, vol, spacing = _core.grid_2d(lo, hi, counts, dz["centring"], g["thickness"])
        except PeripointError as e:
            raise CaseError(str(e)) from None
        if max(spacing) > MAX_CELL_RATIO * min(spacing):
            # Families and clouds assume cells of similar sides; the neighbour search also slows
            # with the ratio (43 s for 85 nodes at 1e18).
            raise CaseError(
                f"{key}: the cells are {spacing[0]:.4g} m by {spacing[1]:.4g} m, sides more than "
                f"{MAX_CELL_RATIO} times apart; give node counts in proportion to the plate's sides"
            )
        self.positions = pos
        self.volumes = vol
        self.spacing = spacing  # (dx, dy)
        self.counts = tuple(counts)
        self.lo, self.hi = lo, hi

    @property
    def nodes(self) -> int:
        return len(self.volumes)

    def edge_rows(self, edge: str, rows: int) -> np.ndarray:
        axis, side = EDGE_AXIS[edge]
        c = self.positions[:, axis]
        h = self.spacing[axis]
        if side > 0:
            return np.nonzero(c >= c.max() - (rows - 0.5) * h)[0]
        return np.nonzero(c <= c.min() + (rows - 0.5) * h)[0]

    def select(self, key: str, region: dict) -> np.ndarray:
        """Node indices of a region (rectangle or edge rows); empty is an error naming `key`."""
        if region.get("edge") is not None:
            idx = self.edge_rows(region["edge"], region.get("rows", 1))
        else:
            tol = 1e-9 * min(self.spacing)
            mask = np.ones(self.nodes, dtype=bool)
            for axis, name in enumerate("xy"):
                r = region.get(name)
                if r is not None:
                    c = self.positions[:, axis]
                    mask &= (c >= r[0] - tol) & (c <= r[1] + tol)
            idx = np.nonzero(mask)[0]
        if idx.size == 0:
            raise CaseError(f"{key}: the region selects no node; enlarge it or check its coordinates (m)")
        return idx


OUTWARD = {"left": (-1.0, 0.0), "right": (1.0, 0.0), "bottom": (0.0, -1.0), "top": (0.0, 1.0)}


def material_constants(case: Case, horizon: float) -> tuple[float, float]:
    """PMB plane-stress micromodulus c [N/m^6] and critical stretch s0 (SPEC 1.2)."""
    m, h = case["material"], case["geometry"]["thickness"]
    if m["s0"] is not None:
        denominator = math.pi * h * horizon * horizon * horizon
        c, s0 = (9.0 * m["E"] / denominator if denominator > 0 else math.inf), m["s0"]
    else:
        c, s0 = _core.pmb_plane_stress(m["E"], m["G0"], h, horizon)
    if not (0 < c < math.inf and 0 < s0 < math.inf):
        # Extreme moduli, horizons or thicknesses over- or underflow the constants.
        raise CaseError(
            f"material.E: with horizon {horizon:.4g} m and thickness {h:.4g} m it gives the "
            f"micromodulus c = {c:.4g} N/m^6 and critical stretch s0 = {s0:.4g}, which must be "
            "positive and finite; check material.E, material.G0 or s0, discretization.horizon "
            "and geometry.thickness"
        )
    return c, s0


def horizon_of(case: Case, grid: Grid) -> float:
    dz = case["discretization"]
    if dz["horizon"] is not None:
        return dz["horizon"]
    return dz["horizon_factor"] * max(grid.spacing)


def traction_nodes(grid: Grid, key: str, t: dict) -> tuple[np.ndarray, str]:
    """The boundary nodes a traction acts on, and their edge. A rectangle that reaches off the
    boundary is an error: a traction is a boundary condition."""
    tol = 1e-9 * min(grid.spacing)
    idx = grid.edge_rows(t["edge"], 1) if t["edge"] else np.arange(grid.nodes)
    for axis, name in enumerate("xy"):
        r = t.get(name)
        if r is not None:
            c = grid.positions[idx, axis]
            idx = idx[(c >= r[0] - tol) & (c <= r[1] + tol)]
    if idx.size == 0:
        raise CaseError(f"{key}: the region selects no node; enlarge it or check its coordinates (m)")
    if t["edge"]:
        return idx, t["edge"]
    for edge in EDGE_AXIS:
        if np.isin(idx, grid.edge_rows(edge, 1)).all():
            return idx, edge
    off = idx[~np.isin(idx, np.concatenate([grid.edge_rows(e, 1) for e in EDGE_AXIS]))]
    p = grid.positions[off[0]] if off.size else grid.positions[idx[0]]
    raise CaseError(
        f"{key}: the region holds {max(off.size, 1)} node(s) off a single boundary edge (e.g. at "
        f"({p[0]:.4g}, {p[1]:.4g}) m); a traction acts on boundary nodes: give edge = 'top' ... "
        "or a rectangle on one edge"
    )


def boundary_faces(grid: Grid, notches: list) -> tuple[np.ndarray, list[str]]:
    """FPM traction faces as rows (node, n_x, n_y, h_f, t_x, t_y, rise time) with t = 0, and
    the edge each belongs to: every node of the outermost rows of each edge (corners get two
    faces), and the nodes next to each notch face, with the normal pointing out of the material
    into the notch (SPEC 2.6; the notch faces are traction free)."""
    rows, labels = [], []
    for edge, normal in OUTWARD.items():
        axis = EDGE_AXIS[edge][0]
        for i in grid.edge_rows(edge, 1):
            rows.append((i, *normal, grid.spacing[axis], 0.0, 0.0, 0.0))
            labels.append(edge)
    p = grid.positions
    for seg in notches:
        a, b = np.array(seg[:2]), np.array(seg[2:])
        d = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-d[1], d[0]])
        h = abs(nrm[0]) * grid.spacing[0] + abs(nrm[1]) * grid.spacing[1]
        t = (p - a) @ d / np.linalg.norm(b - a)
        side = (p - a) @ nrm
        near = (t >= 0) & (t <= 1) & (np.abs(side) < h)
        for i in np.nonzero(near)[0]:
            n = nrm if side[i] < 0 else -nrm
            rows.append((i, n[0], n[1], h, 0.0, 0.0, 0.0))
            labels.append("notch")
    return np.array(rows, dtype=float).reshape(-1, 7), labels


def pd_mask(case: Case, grid: Grid) -> np.ndarray:
    """Which nodes are PD: all (kind 'pd'), none ('fpm'), or those in any [[pd_zone]]."""
    kind = case["model"]["kind"]
    if kind != "coupled":
        return np.full(grid.nodes, kind == "pd")
    from matplotlib.path import Path as PolygonPath

    tol = 1e-9 * min(grid.spacing)
    p = grid.positions
    mask = np.zeros(grid.nodes, dtype=bool)
    for k, z in enumerate(case["pd_zone"]):
        if z["polygon"] is not None:
            inside = PolygonPath(z["polygon"]).contains_points(p, radius=tol) | PolygonPath(
                z["polygon"]
            ).contains_points(p, radius=-tol)
        elif z["segment"] is not None:
            inside = segment_distance(p, z["segment"]) <= z["distance"] + tol
        else:
            inside = np.ones(grid.nodes, dtype=bool)
            for axis, name in enumerate("xy"):
                r = z[name]
                if r is not None:
                    inside &= (p[:, axis] >= r[0] - tol) & (p[:, axis] <= r[1] + tol)
        if not inside.any():
            raise CaseError(
                f"pd_zone[{k}]: the region selects no node; enlarge it or check its coordinates (m)"
            )
        mask |= inside
    if mask.all():
        raise CaseError("pd_zone: the PD zones cover every node; use model.kind = 'pd'")
    return mask


def _switch_check_interval(case: Case, spacing: float) -> int:
    """Steps between switching checks: a crack runs at most at the Rayleigh speed, so checking
    every time it could have advanced half a grid spacing keeps the PD zone ahead of it.
    Rayleigh speed from the shear speed by Viktorov's fit c_R = c_s (0.862 + 1.14 nu)/(1 + nu)."""
    m, dt = case["material"], case["time"]["dt"]
    if dt is None:
        return 1
    c_s = math.sqrt(m["E"] / (2.0 * (1.0 + m["nu"]) * m["density"]))
    c_r = c_s * (0.862 + 1.14 * m["nu"]) / (1.0 + m["nu"])
    if not 0 < c_r * dt < math.inf:
        return 1
    return int(max(1.0, min(0.5 * spacing / (c_r * dt), 2.0**32)))


def build_engine(case: Case, grid: Grid | None = None):
    """Construct the engine body; returns (engine, grid, derived constants)."""
    grid = grid or Grid(case)
    n = grid.nodes
    kind = case["model"]["kind"]
    pd_nodes = pd_mask(case, grid)
    has_pd, has_fpm = kind in ("pd", "coupled"), kind in ("fpm", "coupled")
    spacing = math.sqrt(grid.spacing[0] * grid.spacing[1])
    if has_pd:
        # Families hold every node within delta + dx/2: at most (2m + 2)^2 with m = delta/dx.
        m = horizon_of(case, grid) / min(grid.spacing)
        family = int(min(grid.counts[0], 2 * m + 2) * min(grid.counts[1], 2 * m + 2))
        dz = case["discretization"]
        key = "discretization.horizon" if dz["horizon"] is not None else "discretization.horizon_factor"
        check_size(key, grid.counts, family, case["fpm"]["cloud_size"] if has_fpm else 0)
    elif has_fpm:
        check_size("fpm.cloud_size", grid.counts, 0, case["fpm"]["cloud_size"])

    notches = []
    for k, nt in enumerate(case["notch"]):
        seg = (*nt["start"], *nt["end"])
        d = segment_distance(grid.positions, seg)
        if d.min() < 1e-6 * spacing:
            raise CaseError(
                f"notch[{k}]: passes through node(s) at {grid.positions[np.argmin(d)].tolist()}; "
                "shift it between node rows (by half a spacing)"
            )
        notches.append(seg)

    loads = []
    faces, labels = None, None
    if has_fpm:
        # Faces belong to FPM nodes only; the PD-FPM interface is no boundary.
        faces, labels = boundary_faces(grid, notches)
        keep = ~pd_nodes[faces[:, 0].astype(int)]
        faces, labels = faces[keep], [lb for lb, k in zip(labels, keep) if k]
    for k, t in enumerate(case["traction"]):
        idx, edge = traction_nodes(grid, f"traction[{k}]", t)
        rise = t["rise_time"] or 0.0 if t["amplitude"] == "ramp" else 0.0
        # The traction acts on whichever node kind sits on the edge. PD: a body force on the
        # outermost row, b = t/h (SPEC 4.1). FPM: the traction of that edge's faces (SPEC 2.6).
        on_pd = idx[pd_nodes[idx]]
        if on_pd.size:
            h = grid.spacing[EDGE_AXIS[edge][0]]
            b = [v / h for v in t["value"]]
            if not all(math.isfinite(v) for v in b):
                raise CaseError(
                    f"traction[{k}].value: {t['value']} Pa over the row spacing {h:.4g} m is a body "
                    "force beyond floating point; give a traction in Pa of a physical size"
                )
            loads.append((on_pd.astype(np.uint32), b, t["amplitude"], rise))
        if has_fpm:
            on = np.array([lb == edge for lb in labels], dtype=bool) & np.isin(faces[:, 0].astype(int), idx)
            faces[on, 4:6] += t["value"]
            faces[on, 6] = rise
    for k, bf in enumerate(case["body_force"]):
        idx = grid.select(f"body_force[{k}]", bf)
        loads.append((idx.astype(np.uint32), list(bf["value"]), bf["amplitude"], bf["rise_time"] or 0.0))

    constraints = []
    for k, cs in enumerate(case["constraint"]):
        idx = grid.select(f"constraint[{k}]", cs).astype(np.uint32)
        comps = {"x": [0], "y": [1], "both": [0, 1]}[cs["component"]]
        if cs["displacement"] is not None:
            motion, value = "displacement", cs["displacement"]
        else:
            motion, value = "velocity", cs["velocity"]
        for comp in comps:
            constraints.append((idx, comp, motion, value))

    v0 = None
    if case["initial_velocity"]:
        v0 = np.zeros((n, 2))
        for k, iv in enumerate(case["initial_velocity"]):
            v0[grid.select(f"initial_velocity[{k}]", iv)] = iv["value"]

    m = case["material"]
    derived: dict = {}
    pd_args = fpm_args = None
    if has_pd:
        delta = horizon_of(case, grid)
        if not delta > spacing:
            raise CaseError(
                f"discretization.horizon: {delta} m is not larger than the grid spacing {spacing:.4g} m; "
                "use 3 to 4 spacings"
            )
        c, s0 = material_constants(case, delta)
        no_fail = np.zeros(n, dtype=bool)
        for k, r in enumerate(case["no_fail"]):
            no_fail[grid.select(f"no_fail[{k}]", r)] = True
        pd_args = (c, s0, delta, spacing, notches, no_fail, case["run"]["breaking"])
        derived.update(
            micromodulus_N_per_m6=c, critical_stretch=s0, horizon_m=delta, no_fail_nodes=int(no_fail.sum())
        )
    if has_fpm:
        f = case["fpm"]
        fpm_args = (
            m["E"],
            m["nu"],
            m["plane"],
            f["cloud_size"],
            f["q"],
            f["beta"],
            spacing,
            notches,
            faces,
            f["boundary"],
        )
        derived.update(
            fpm_cloud_size=f["cloud_size"], fpm_q=f["q"], fpm_beta=f["beta"], boundary_faces=len(faces)
        )

    sw = case["switching"]
    switching = None
    if sw["enabled"]:
        buffer = spacing if sw["buffer"] is None else sw["buffer"]
        check_every = sw["check_every"] or _switch_check_interval(case, spacing)
        switching = (sw["chi"], buffer, sw["measure"], check_every)
        derived.update(
            switching_chi=sw["chi"],
            switching_buffer_m=buffer,
            switching_measure=sw["measure"],
            switching_check_every=check_every,
        )

    t = case["time"]
    try:
        engine = _core.Simulation2D(
            grid.positions,
            grid.volumes,
            m["density"],
            loads,
            constraints,
            pd=pd_args,
            fpm=fpm_args,
            fpm_nodes=np.nonzero(~pd_nodes)[0].astype(np.uint32) if kind == "coupled" else None,
            initial_velocity=v0,
            dt=t["dt"],
            safety_factor=t["safety_factor"],
            damping=t["damping"],
            threads=case["run"]["threads"],
            energy_every=case["output"]["energy_every"],
            switching=switching,
        )
    except _core.DivergenceError:
        raise
    except PeripointError as e:
        raise CaseError(str(e)) from None
    if not 0 < engine.dt < math.inf and case["run"]["kind"] != "static":
        raise CaseError(
            f"time.dt: the time step is {engine.dt:.4g} s (stable step {engine.dt_stable:.4g} s); "
            "check material.E, material.density and the spacing"
        )
    if case["run"]["kind"] == "static":
        steps = 0
    elif t["steps"] is not None:
        steps = t["steps"]
    else:
        n = t["end"] / engine.dt
        if n < 1 - 1e-9:
            # Less than one step: rounded down the run computes nothing, rounded up it ends
            # later than asked by more than its own length.
            raise CaseError(
                f"time.end: {t['end']:.4g} s is shorter than one time step ({engine.dt:.4g} s); give "
                f"time.end of at least {engine.dt:.4g} s, or time.steps"
            )
        steps = math.ceil(n - 1e-9) if n < MAX_STEPS else MAX_STEPS + 1
    if steps > MAX_STEPS:
        key = "time.steps" if t["steps"] is not None else "time.end"
        raise CaseError(
            f"{key}: more than {MAX_STEPS:.0e} steps of {engine.dt:.4g} s; shorten the run or check time.dt"
        )
    derived.update(
        spacing_m=list(grid.spacing),
        grid_nodes=list(grid.counts),
        dt_s=engine.dt,
        dt_stable_s=engine.dt_stable,
        dt_stable_pd_s=engine.dt_stable_pd,
        dt_stable_fpm_s=engine.dt_stable_fpm,
        steps=steps,
        end_time_s=steps * engine.dt,
        nodes=engine.nodes,
        bonds=engine.bonds,
        pd_nodes=int(pd_nodes.sum()),
        pd_fraction=float(pd_nodes.mean()),
    )
    if engine.fpm_condition is not None:
        cond, node = engine.fpm_condition
        derived.update(fpm_worst_condition=cond, fpm_worst_condition_at_m=grid.positions[node].tolist())
    return engine, grid, derived
