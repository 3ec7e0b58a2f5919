"""Case files: TOML in, a validated `Case` out, every default filled in.

The schema below is the single source of truth for keys, types, units and defaults; the
README's case-file reference is written from it. Unknown keys, wrong types, out-of-range values
and empty regions raise `CaseError` naming the key.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from .errors import CaseError

# --- schema -----------------------------------------------------------------------------------
# key: (type, default, unit/meaning). REQUIRED marks keys without a default. Types: "float",
# "int", "bool", "str", "vec2" (two floats), "range" (two increasing floats), or a tuple of
# allowed strings.
REQUIRED = object()

SECTIONS: dict[str, dict[str, tuple[Any, Any, str]]] = {
    "case": {
        "name": ("str", "case", "name used in outputs"),
        "description": ("str", "", "free text"),
    },
    "model": {
        "kind": (
            ("pd", "fpm", "coupled"),
            "pd",
            "PD everywhere, the Finite Point Method everywhere, or PD in the [[pd_zone]] regions and FPM elsewhere",
        ),
    },
    "geometry": {
        "x": ("range", REQUIRED, "m, plate extent [x0, x1]"),
        "y": ("range", REQUIRED, "m, plate extent [y0, y1]"),
        "thickness": ("float", 1.0e-3, "m, plate thickness h (V = dx dy h)"),
    },
    "discretization": {
        "spacing": ("float", None, "m, grid spacing dx = dy (give this or nodes)"),
        "nodes": ("ivec2", None, "nodes along x and y (give this or spacing)"),
        "centring": (("cell", "vertex"), "cell", "nodes at cell centres or on cell vertices"),
        "horizon": ("float", None, "m, horizon delta (give this or horizon_factor)"),
        "horizon_factor": ("float", None, "m = delta / dx (give this or horizon)"),
    },
    "material": {
        "model": (("pmb",), "pmb", "bond-based prototype microelastic brittle"),
        "E": ("float", REQUIRED, "Pa, Young's modulus"),
        "nu": (
            "float",
            1.0 / 3.0,
            "Poisson ratio; bond-based PD in plane stress fixes it to 1/3, FPM takes any in (-1, 0.5)",
        ),
        "density": ("float", REQUIRED, "kg/m^3"),
        "G0": ("float", None, "J/m^2, fracture energy (PD: give this or s0)"),
        "s0": ("float", None, "critical stretch (PD: give this or G0)"),
        "plane": (("stress", "strain"), "stress", "2D assumption (PD: stress only)"),
    },
    "fpm": {
        "cloud_size": ("int", 13, "nodes per FPM cloud (nearest visible nodes, ties kept; 9 to 13 advised)"),
        "q": ("float", 1.1, "weight support r = q x farthest cloud node (SPEC 2.2)"),
        "beta": ("float", 0.25, "Gaussian width c = beta x r (SPEC 2.2)"),
        "boundary": (
            ("collocation", "fic"),
            "collocation",
            "traction boundary rows: massless collocation (stable) or the FIC equation of motion",
        ),
    },
    "switching": {
        "enabled": (
            "bool",
            False,
            "adaptive switching: FPM nodes turn PD ahead of the crack (model.kind = 'coupled')",
        ),
        "chi": ("float", 0.6, "trigger at measure >= chi x s0, 0 <= chi <= 1 (SPEC 3.3)"),
        "measure": (
            ("stretch", "relative_displacement"),
            "stretch",
            "pair measure: bond stretch (rotation invariant) or the seed's literal relative displacement (SPEC 3.3)",
        ),
        "buffer": (
            "float",
            None,
            "m, FPM nodes within this distance of a trigger pair's end (or a late-switched node) switch with it (default: 1 grid spacing; 0 to the horizon)",
        ),
        "check_every": (
            "int",
            None,
            "steps between checks of the front (default: the steps a crack at the Rayleigh speed needs for half a grid spacing, at least 1; bonds that break towards FPM nodes are caught every step)",
        ),
    },
    "time": {
        "dt": ("float", None, "s, time step (default: safety_factor x stable step)"),
        "safety_factor": ("float", 0.8, "fraction of the stable step used when dt is not given"),
        "end": ("float", None, "s, end time, at least one time step (give this or steps)"),
        "steps": ("int", None, "number of steps (give this or end)"),
        "damping": ("float", 0.0, "1/s, mass-proportional damping a -= damping v (0: none)"),
    },
    "output": {
        "frames": ("int", 50, "VTU frames written over the run (plus t = 0)"),
        "every": ("int", None, "steps between VTU frames (overrides frames)"),
        "vtu": ("bool", True, "write the ParaView series"),
        "damage_png": ("bool", True, "write damage.png"),
        "energy_every": ("int", 20, "steps between energy samples (energy.csv)"),
        "tip_every": ("int", 10, "steps between crack-tip samples (crack_tip.csv)"),
        "damage_threshold": ("float", 0.35, "damage above which a node counts as cracked"),
        "min_branch_length": ("float", None, "m, shortest branch counted (default 2 x horizon)"),
        "checkpoint_every": (
            "int",
            None,
            "steps between checkpoints (checkpoint.npz, the complete state to restart from; none by default)",
        ),
    },
    "run": {
        "kind": (
            ("dynamic", "static"),
            "dynamic",
            "explicit dynamics, or an elastostatic solve (FPM or coupled; PD bonds linearised)",
        ),
        "threads": ("int", 0, "worker threads (0: all cores)"),
        "breaking": ("bool", True, "false: bonds never break (elastic run)"),
        "progress": ("bool", True, "show a progress bar on a terminal"),
    },
}

REGION_KEYS = {
    "x": ("interval", None, "m, [x0, x1] of a rectangle (inclusive; x0 = x1 selects a line)"),
    "y": ("interval", None, "m, [y0, y1] of a rectangle (inclusive; y0 = y1 selects a line)"),
    "edge": (("top", "bottom", "left", "right"), None, "nodes of the outermost rows at that edge"),
    "rows": ("int", 1, "how many rows from the edge"),
}

ARRAYS: dict[str, dict[str, tuple[Any, Any, str]]] = {
    "notch": {
        "start": ("vec2", REQUIRED, "m, first end of the segment"),
        "end": ("vec2", REQUIRED, "m, second end (the crack tip)"),
    },
    "no_fail": dict(REGION_KEYS),
    "traction": {
        "edge": (
            ("top", "bottom", "left", "right"),
            None,
            "loaded edge (or give a rectangle of boundary nodes)",
        ),
        "x": ("interval", None, "m, limits the loaded nodes to x0 <= x <= x1"),
        "y": ("interval", None, "m, limits the loaded nodes to y0 <= y <= y1"),
        "value": ("vec2", REQUIRED, "Pa, traction vector; applied as b = t/dy on the outer row"),
        "amplitude": (("step", "ramp"), "step", "time history"),
        "rise_time": ("float", None, "s, ramp duration (amplitude = 'ramp')"),
    },
    "body_force": {
        **REGION_KEYS,
        "value": ("vec2", REQUIRED, "N/m^3, body force density"),
        "amplitude": (("step", "ramp"), "step", "time history"),
        "rise_time": ("float", None, "s, ramp duration (amplitude = 'ramp')"),
    },
    "constraint": {
        **REGION_KEYS,
        "component": (("x", "y", "both"), "both", "which displacement components"),
        "displacement": ("float", None, "m, held displacement (give this or velocity)"),
        "velocity": ("float", None, "m/s, prescribed velocity (give this or displacement)"),
    },
    "pd_zone": {
        "x": ("interval", None, "m, [x0, x1] of a rectangle (inclusive)"),
        "y": ("interval", None, "m, [y0, y1] of a rectangle (inclusive)"),
        "polygon": ("polygon", None, "m, [[x, y], ...] vertices of a polygon (nodes inside it)"),
        "segment": ("vec4", None, "m, [x0, y0, x1, y1]: nodes within `distance` of this segment"),
        "distance": ("float", None, "m, half-width of the band around `segment`"),
    },
    "initial_velocity": {
        **REGION_KEYS,
        "value": ("vec2", REQUIRED, "m/s"),
    },
}


def _shown(key: str) -> str:
    """A key as the message shows it: quoted when empty or when it holds a line break or other
    control."""
    return key if key and key.isprintable() else repr(key)


def _fmt_allowed(keys) -> str:
    return ", ".join(sorted(keys))


def _check_type(key: str, kind, value):
    def num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if isinstance(kind, tuple):
        if value not in kind:
            raise CaseError(f"{key}: {value!r} is not one of {', '.join(repr(k) for k in kind)}")
        return value
    if kind == "float":
        if not num(value) or not math.isfinite(value):
            raise CaseError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise CaseError(f"{key}: expected an integer, got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise CaseError(f"{key}: expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise CaseError(f"{key}: expected a string, got {value!r}")
        return value
    if kind == "vec4":
        if not (
            isinstance(value, list) and len(value) == 4 and all(num(v) and math.isfinite(v) for v in value)
        ):
            raise CaseError(f"{key}: expected four numbers [x0, y0, x1, y1], got {value!r}")
        return [float(v) for v in value]
    if kind == "polygon":
        ok = isinstance(value, list) and len(value) >= 3
        ok = ok and all(
            isinstance(p, list) and len(p) == 2 and all(num(v) and math.isfinite(v) for v in p) for p in value
        )
        if not ok:
            raise CaseError(f"{key}: expected at least three points [[x, y], ...], got {value!r}")
        return [[float(v) for v in p] for p in value]
    if kind in ("vec2", "range", "interval", "ivec2"):
        ok = isinstance(value, list) and len(value) == 2
        ok = ok and all(
            (isinstance(v, int) and not isinstance(v, bool)) if kind == "ivec2" else num(v) for v in value
        )
        if not ok or not all(math.isfinite(v) for v in value):
            what = "two integers" if kind == "ivec2" else "two numbers"
            raise CaseError(f"{key}: expected {what} [a, b], got {value!r}")
        if kind == "range" and not value[1] > value[0]:
            raise CaseError(f"{key}: the range {value} is empty; give [low, high] with high > low")
        if kind == "interval" and not value[1] >= value[0]:
            raise CaseError(f"{key}: the interval {value} is reversed; give [low, high] with high >= low")
        return [float(v) for v in value] if kind != "ivec2" else list(value)
    raise AssertionError(kind)


def _fill(prefix: str, schema, given: dict) -> dict:
    if not isinstance(given, dict):
        raise CaseError(f"{prefix}: expected a table, got {given!r}")
    unknown = set(given) - set(schema)
    if unknown:
        k = sorted(unknown)[0]
        raise CaseError(f"{prefix}.{_shown(k)}: unknown key; allowed keys are {_fmt_allowed(schema)}")
    out = {}
    for key, (kind, default, _) in schema.items():
        if key in given:
            out[key] = _check_type(f"{prefix}.{key}", kind, given[key])
        elif default is REQUIRED:
            raise CaseError(f"{prefix}.{key}: missing; {schema[key][2]}")
        else:
            out[key] = default
    return out


def _positive(key: str, value, unit: str):
    if value is not None and not value > 0:
        raise CaseError(f"{key}: must be positive ({unit}), got {value}")


def _exactly_one(section: str, a: str, b: str, d: dict, required=True):
    if d[a] is not None and d[b] is not None:
        raise CaseError(f"{section}.{a}: give either {a} or {b}, not both")
    if required and d[a] is None and d[b] is None:
        raise CaseError(f"{section}.{a}: missing; give {a} or {b}")


@dataclass
class Case:
    """A validated case: `data` holds every section with defaults filled in (SI units)."""

    data: dict
    source: Path | None = None
    derived: dict = field(default_factory=dict)

    def __getitem__(self, key: str):
        return self.data[key]

    @property
    def name(self) -> str:
        return self.data["case"]["name"]


def validate(raw: dict, source: Path | None = None) -> Case:
    if not isinstance(raw, dict):
        raise CaseError("case: expected a TOML table at the top level")
    allowed = set(SECTIONS) | set(ARRAYS)
    unknown = set(raw) - allowed
    if unknown:
        k = sorted(unknown)[0]
        raise CaseError(f"{_shown(k)}: unknown section; allowed sections are {_fmt_allowed(allowed)}")
    # [run] first: whether [time] is required depends on run.kind, and a mistyped kind must be
    # named as such, not reported as a missing [time].
    data: dict[str, Any] = {"run": _fill("run", SECTIONS["run"], raw.get("run", {}))}
    static = data["run"]["kind"] == "static"
    for required in ("geometry", "discretization", "material") + (() if static else ("time",)):
        if required not in raw:
            raise CaseError(f"{required}: missing section [{required}]")
    for sec, schema in SECTIONS.items():
        data[sec] = _fill(sec, schema, raw.get(sec, {}))
    for sec, schema in ARRAYS.items():
        items = raw.get(sec, [])
        if isinstance(items, dict):
            items = [items]
        if not isinstance(items, list):
            raise CaseError(f"{sec}: expected one or more [[{sec}]] tables")
        data[sec] = [_fill(f"{sec}[{k}]", schema, it) for k, it in enumerate(items)]

    name = data["case"]["name"]
    if (
        not name
        or name in (".", "..")
        or len(name) > 200
        or any(c in name for c in "/\\")
        or not name.isprintable()
    ):
        # The name is part of every output file's name (and of the default output folder).
        raise CaseError(
            f"case.name: {name!r} cannot name files; use up to 200 printable characters without / or \\"
        )
    g, dz, m, t, o = data["geometry"], data["discretization"], data["material"], data["time"], data["output"]
    pd = data["model"]["kind"] in ("pd", "coupled")
    static = data["run"]["kind"] == "static"
    _positive("geometry.thickness", g["thickness"], "m")
    _exactly_one("discretization", "spacing", "nodes", dz)
    _exactly_one("discretization", "horizon", "horizon_factor", dz, required=pd)
    _positive("discretization.spacing", dz["spacing"], "m")
    _positive("discretization.horizon", dz["horizon"], "m")
    _positive("discretization.horizon_factor", dz["horizon_factor"], "horizon / spacing")
    if dz["nodes"] is not None and min(dz["nodes"]) < 2:
        raise CaseError(f"discretization.nodes: need at least 2 nodes per axis, got {dz['nodes']}")
    _positive("material.E", m["E"], "Pa")
    _positive("material.density", m["density"], "kg/m^3")
    _exactly_one("material", "G0", "s0", m, required=pd)
    _positive("material.G0", m["G0"], "J/m^2")
    _positive("material.s0", m["s0"], "dimensionless")
    if pd and abs(m["nu"] - 1.0 / 3.0) > 1e-6:
        raise CaseError(
            f"material.nu: bond-based PD in plane stress has nu = 1/3, got {m['nu']}; "
            "remove the key or set nu = 0.3333333333333333"
        )
    if pd and m["plane"] != "stress":
        raise CaseError(
            "material.plane: bond-based PD is implemented for plane stress only; set plane = 'stress'"
        )
    if not -1.0 < m["nu"] < 0.5:
        raise CaseError(f"material.nu: must lie in (-1, 0.5) for a stable elastic solid, got {m['nu']}")
    if data["model"]["kind"] == "pd" and static:
        raise CaseError(
            "run.kind: static solves need model.kind = 'fpm' or 'coupled' (PD alone runs dynamic)"
        )
    if data["model"]["kind"] == "coupled" and not data["pd_zone"]:
        raise CaseError("pd_zone: a coupled body needs at least one [[pd_zone]] region where nodes are PD")
    if data["switching"]["enabled"] and data["model"]["kind"] != "coupled":
        raise CaseError(
            "switching.enabled: needs model.kind = 'coupled' (an initial [[pd_zone]] and FPM elsewhere)"
        )
    if not 0.0 <= data["switching"]["chi"] <= 1.0:
        raise CaseError(
            f"switching.chi: must lie in [0, 1] (a fraction of the critical stretch), got {data['switching']['chi']}"
        )
    if data["switching"]["check_every"] is not None and data["switching"]["check_every"] < 1:
        raise CaseError(
            f"switching.check_every: must be at least 1 step, got {data['switching']['check_every']}"
        )
    if data["switching"]["buffer"] is not None and data["switching"]["buffer"] < 0.0:
        raise CaseError(f"switching.buffer: must be >= 0 (m), got {data['switching']['buffer']}")
    if data["model"]["kind"] != "coupled" and data["pd_zone"]:
        raise CaseError("pd_zone: only used with model.kind = 'coupled'; remove it or set kind = 'coupled'")
    for k, z in enumerate(data["pd_zone"]):
        given = [n for n in ("x", "polygon", "segment") if z[n] is not None] + (
            ["y"] if z["y"] is not None and z["x"] is None else []
        )
        if len(given) != 1:
            raise CaseError(
                f"pd_zone[{k}]: give exactly one of a rectangle (x, y), a polygon, or a segment with a distance"
            )
        if z["segment"] is not None and not (z["distance"] or 0) > 0:
            raise CaseError(f"pd_zone[{k}].distance: needed with segment, a positive length in m")
    f = data["fpm"]
    if f["cloud_size"] < 6:
        raise CaseError(f"fpm.cloud_size: a quadratic fit needs at least 6 nodes, got {f['cloud_size']}")
    if f["q"] < 1.0:
        raise CaseError(f"fpm.q: must be >= 1 (the support reaches the farthest cloud node), got {f['q']}")
    _positive("fpm.beta", f["beta"], "fraction of the support")
    _positive("time.damping", t["damping"] if t["damping"] != 0 else None, "1/s")
    _positive("time.dt", t["dt"], "s")
    _exactly_one("time", "end", "steps", t, required=not static)
    _positive("time.end", t["end"], "s")
    _positive("time.steps", t["steps"], "steps")
    if not 0 < t["safety_factor"] <= 1:
        raise CaseError(f"time.safety_factor: must lie in (0, 1], got {t['safety_factor']}")
    for key in ("frames", "energy_every", "tip_every"):
        _positive(f"output.{key}", o[key], "count")
    _positive("output.every", o["every"], "steps")
    _positive("output.checkpoint_every", o["checkpoint_every"], "steps")
    _positive("output.min_branch_length", o["min_branch_length"], "m")
    if not 0 < o["damage_threshold"] < 1:
        raise CaseError(f"output.damage_threshold: must lie in (0, 1), got {o['damage_threshold']}")
    if data["run"]["threads"] < 0:
        raise CaseError("run.threads: must be >= 0 (0 uses every core)")

    box = (g["x"], g["y"])
    for k, n in enumerate(data["notch"]):
        for end in ("start", "end"):
            p = n[end]
            if not (box[0][0] <= p[0] <= box[0][1] and box[1][0] <= p[1] <= box[1][1]):
                raise CaseError(
                    f"notch[{k}].{end}: point {p} lies outside the plate "
                    f"x in {box[0]}, y in {box[1]}; move it inside"
                )
        if n["start"] == n["end"]:
            raise CaseError(f"notch[{k}]: start and end coincide; a notch needs a length")
    for sec in ("no_fail", "body_force", "constraint", "initial_velocity"):
        for k, r in enumerate(data[sec]):
            _check_region(f"{sec}[{k}]", r)
    for k, tr in enumerate(data["traction"]):
        if tr["edge"] is None and tr["x"] is None and tr["y"] is None:
            raise CaseError(f"traction[{k}]: needs edge = 'top' ... or a rectangle x, y of boundary nodes")
    for k, c in enumerate(data["constraint"]):
        if static and c["velocity"] is not None:
            raise CaseError(f"constraint[{k}].velocity: a static solve takes displacements only")
    for sec in ("traction", "body_force"):
        for k, ld in enumerate(data[sec]):
            if ld["amplitude"] == "ramp":
                if ld["rise_time"] is None:
                    raise CaseError(f"{sec}[{k}].rise_time: needed with amplitude = 'ramp' (in s)")
                _positive(f"{sec}[{k}].rise_time", ld["rise_time"], "s")
    for k, c in enumerate(data["constraint"]):
        _exactly_one(f"constraint[{k}]", "displacement", "velocity", c)
    return Case(data=data, source=source)


def _check_region(key: str, r: dict):
    has_rect = r["x"] is not None or r["y"] is not None
    if has_rect and r["edge"] is not None:
        raise CaseError(f"{key}: give either a rectangle (x, y) or an edge, not both")
    if not has_rect and r["edge"] is None:
        raise CaseError(f"{key}: needs a region: x = [x0, x1] and/or y = [y0, y1], or edge = 'top' ...")
    if r["rows"] < 1:
        raise CaseError(f"{key}.rows: must be at least 1")


def _set_dotted(raw: dict, key: str, value):
    """Apply one override: 'section.key' or, for [[array]] sections, 'section.N.key'."""
    shown = _shown(key)
    parts = key.replace("__", ".").split(".")
    if not all(parts):
        raise CaseError(
            f"{shown}: a dotted key with an empty part; give section.key or array.N.key, "
            "e.g. time.dt or traction.0.value"
        )
    d = raw
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        above = _shown(parts[i - 1]) if i else ""
        # An [[array]] of tables (or an empty array) is indexed by entry number; any other list
        # is a value such as [x, y], which is replaced whole.
        if isinstance(d, list) and all(isinstance(e, dict) for e in d):
            if not last and p.isdigit() and int(p) < len(d):
                d = d[int(p)]
            elif not last:
                raise CaseError(f"{shown}: no entry {_shown(p)} in [[{above}]] (it has {len(d)})")
            elif p.isdigit():
                example = next(iter(ARRAYS.get(parts[i - 1], {"key": None})))
                raise CaseError(
                    f"{shown}: an entry of [[{above}]] is a table; set one of its keys, e.g. {shown}.{example}"
                )
            else:
                raise CaseError(f"{shown}: name the entry, e.g. {_shown('.'.join([*parts[:-1], '0', p]))}")
        elif not isinstance(d, dict):
            raise CaseError(
                f"{shown}: {parts[i - 1]!r} is a value, not a table; set {_shown('.'.join(parts[:i]))} whole"
            )
        elif last:
            d[p] = value
        else:
            # An absent [[array]] has no entries: "notch.0.start" is then no entry, not a table.
            d = d.setdefault(p, [] if d is raw and p in ARRAYS else {})


def parse_value(text: str):
    """A --set value: TOML syntax (numbers, true/false, [a, b], "strings"); bare words are strings."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    # More than the one value ("3\nx = 1") is no value either: the rest would be dropped.
    return parsed["v"] if len(parsed) == 1 else text


def load_case(path: str | Path, **overrides) -> Case:
    """Read and validate a TOML case file. Overrides use dotted keys, e.g.
    ``load_case("hb.toml", **{"time.dt": 2e-8})`` or ``load_case("hb.toml", time__dt=2e-8)``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CaseError(f"case file: cannot read {_shown(str(path))}: {e.strerror}") from None
    try:
        # TOML is UTF-8 whatever the locale; a UTF-8 byte-order mark (some Windows editors write
        # one) is dropped, as tomllib would read it as a stray character.
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as e:
        start = data.rfind(b"\n", 0, e.start) + 1
        line = data.count(b"\n", 0, e.start) + 1
        column = len(data[start : e.start].decode("utf-8")) + 1
        raise CaseError(
            f"case file: {_shown(str(path))} is not UTF-8 text (byte 0x{data[e.start]:02x} at line {line}, "
            f"column {column}); save it as UTF-8"
        ) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"case file: {_shown(str(path))} is not valid TOML: {e}") from None
    raw = copy.deepcopy(raw)
    for key, value in overrides.items():
        _set_dotted(raw, key, value)
    return validate(raw, source=path)
