"""From a validated `Case` to an engine body: the node grid, regions, loads, notches and the
derived constants (c, s0, delta, dt, steps)."""

from __future__ import annotations

import math

import numpy as np

from . import _core
from .case import Case
from .errors import CaseError, PeripointError

EDGE_AXIS = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}


class Grid:
    """Node positions, volumes and spacing of the case's regular grid."""

    def __init__(self, case: Case):
        g, dz = case["geometry"], case["discretization"]
        lo = [g["x"][0], g["y"][0]]
        hi = [g["x"][1], g["y"][1]]
        if dz["nodes"] is not None:
            counts = dz["nodes"]
        else:
            h = dz["spacing"]
            extra = 1 if dz["centring"] == "vertex" else 0
            counts = [round((hi[d] - lo[d]) / h) + extra for d in range(2)]
            for d, axis in enumerate("xy"):
                cells = counts[d] - extra
                if cells < 1 or abs(cells * h - (hi[d] - lo[d])) > 1e-6 * h:
                    raise CaseError(
                        f"discretization.spacing: {h} m does not divide the {axis} extent "
                        f"{hi[d] - lo[d]} m into whole cells; pick a divisor or give nodes = [nx, ny]"
                    )
        try:
            pos, vol, spacing = _core.grid_2d(lo, hi, counts, dz["centring"], g["thickness"])
        except PeripointError as e:
            raise CaseError(str(e)) from None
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


def material_constants(case: Case, horizon: float) -> tuple[float, float]:
    """PMB plane-stress micromodulus c [N/m^6] and critical stretch s0 (SPEC 1.2)."""
    m, h = case["material"], case["geometry"]["thickness"]
    c = 9.0 * m["E"] / (math.pi * h * horizon**3)
    if m["s0"] is not None:
        return c, m["s0"]
    c2, s0 = _core.pmb_plane_stress(m["E"], m["G0"], h, horizon)
    return c2, s0


def horizon_of(case: Case, grid: Grid) -> float:
    dz = case["discretization"]
    if dz["horizon"] is not None:
        return dz["horizon"]
    return dz["horizon_factor"] * max(grid.spacing)


def build_engine(case: Case, grid: Grid | None = None):
    """Construct the engine body; returns (engine, grid, derived constants)."""
    grid = grid or Grid(case)
    n = grid.nodes
    delta = horizon_of(case, grid)
    spacing = math.sqrt(grid.spacing[0] * grid.spacing[1])
    if not delta > spacing:
        raise CaseError(
            f"discretization.horizon: {delta} m is not larger than the grid spacing {spacing:.4g} m; "
            "use 3 to 4 spacings"
        )
    c, s0 = material_constants(case, delta)

    notches = []
    for k, nt in enumerate(case["notch"]):
        seg = (*nt["start"], *nt["end"])
        d = _distance_to_segment(grid.positions, seg)
        if d.min() < 1e-6 * spacing:
            raise CaseError(
                f"notch[{k}]: passes through node(s) at {grid.positions[np.argmin(d)].tolist()}; "
                "shift it between node rows (by half a spacing)"
            )
        notches.append(seg)

    no_fail = np.zeros(n, dtype=bool)
    for k, r in enumerate(case["no_fail"]):
        no_fail[grid.select(f"no_fail[{k}]", r)] = True

    loads = []
    for t in case["traction"]:
        idx = grid.edge_rows(t["edge"], 1)
        axis = EDGE_AXIS[t["edge"]][0]
        # Traction as a body force on the outermost row: b = t / (row spacing) (SPEC 4.1).
        b = [v / grid.spacing[axis] for v in t["value"]]
        loads.append((idx.astype(np.uint32), b, t["amplitude"], t["rise_time"] or 0.0))
    for k, bf in enumerate(case["body_force"]):
        idx = grid.select(f"body_force[{k}]", bf)
        loads.append((idx.astype(np.uint32), list(bf["value"]), bf["amplitude"], bf["rise_time"] or 0.0))

    constraints = []
    for k, cs in enumerate(case["constraint"]):
        idx = grid.select(f"constraint[{k}]", cs).astype(np.uint32)
        comps = {"x": [0], "y": [1], "both": [0, 1]}[cs["component"]]
        kind, value = (
            ("displacement", cs["displacement"])
            if cs["displacement"] is not None
            else ("velocity", cs["velocity"])
        )
        for comp in comps:
            constraints.append((idx, comp, kind, value))

    v0 = None
    if case["initial_velocity"]:
        v0 = np.zeros((n, 2))
        for k, iv in enumerate(case["initial_velocity"]):
            v0[grid.select(f"initial_velocity[{k}]", iv)] = iv["value"]

    t = case["time"]
    try:
        engine = _core.PdSimulation2D(
            grid.positions,
            grid.volumes,
            case["material"]["density"],
            c,
            s0,
            delta,
            spacing,
            notches,
            no_fail,
            loads,
            constraints,
            initial_velocity=v0,
            dt=t["dt"],
            safety_factor=t["safety_factor"],
            breaking=case["run"]["breaking"],
            threads=case["run"]["threads"],
            energy_every=case["output"]["energy_every"],
        )
    except _core.DivergenceError:
        raise
    except PeripointError as e:
        raise CaseError(str(e)) from None
    steps = t["steps"] if t["steps"] is not None else math.ceil(t["end"] / engine.dt - 1e-9)
    derived = {
        "micromodulus_N_per_m6": c,
        "critical_stretch": s0,
        "horizon_m": delta,
        "spacing_m": list(grid.spacing),
        "grid_nodes": list(grid.counts),
        "dt_s": engine.dt,
        "dt_stable_s": engine.dt_stable,
        "steps": steps,
        "end_time_s": steps * engine.dt,
        "nodes": engine.nodes,
        "bonds": engine.bonds,
        "no_fail_nodes": int(no_fail.sum()),
    }
    return engine, grid, derived


def _distance_to_segment(p: np.ndarray, seg) -> np.ndarray:
    a = np.array(seg[:2])
    b = np.array(seg[2:])
    d = b - a
    t = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - p, axis=1)
