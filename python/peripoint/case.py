"""Case files: TOML in, a validated `Case` out, every default filled in.

The pydantic models below are the case schema, declared once: each key's type, default, unit
(SI) and help text, and the rules that tie keys together. `peripoint case-reference` writes
docs/case-reference.md from them. Invalid input raises `CaseError`: one line that names the
dotted key (`time.dt`, `notch[0].start`) and the fix.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import tomllib
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple, TypeVar, Union, get_args, get_origin

import annotated_types
import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    FiniteFloat,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    WrapValidator,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError, PydanticUndefined
from typing_extensions import TypeAliasType

from . import _core, shapes
from . import mesh as meshes
from .errors import CaseError

# --- value types --------------------------------------------------------------------------------
# The pydantic error types of the checks below; their context holds the message.
RULE = "case_rule"  # a value or a combination of keys that is not allowed
SHAPE = "case_shape"  # a list value of the wrong form


def _refuse(message: str, *key: str | int, error_type: str = RULE) -> PydanticCustomError:
    """A failed check. `key` leads from the table being validated to the key to name (none:
    the table or value itself); the message says what is wrong and how to fix it."""
    return PydanticCustomError(error_type, "{message}", {"message": message, "key": key})


@dataclass(frozen=True)
class ListShape:
    """Marks a list value type: its kind (the name tests and overrides use) and how the
    reference writes it."""

    kind: str
    shown: str


def _as_a_whole(expected: str) -> WrapValidator:
    """Report a bad list value once, whole ("expected two numbers [a, b], got [1, 'x']"),
    rather than element by element."""

    def check(value, handler):
        try:
            return handler(value)
        except ValidationError:
            raise _refuse(f"expected {expected}, got {value!r}", error_type=SHAPE) from None

    return WrapValidator(check)


def _increasing(value: list[float]) -> list[float]:
    if not value[1] > value[0]:
        raise _refuse(f"the range {value} is empty; give [low, high] with high > low")
    return value


def _not_reversed(value: list[float]) -> list[float]:
    if not value[1] >= value[0]:
        raise _refuse(f"the interval {value} is reversed; give [low, high] with high >= low")
    return value


def _two_nodes_per_axis(value: list[int]) -> list[int]:
    if min(value) < 2:
        raise _refuse(f"need at least 2 nodes per axis, got {value}")
    return value


def _named(name: str, value: Any) -> Any:
    """A list value type under a name of its own. pydantic builds the schema of a named type once
    and refers to it wherever it is used, where it builds an Annotated type again at each use;
    the schema's dozens of ranges and vectors make that a quarter of the time the case schema
    takes to build, which every run pays before it starts."""
    return TypeAliasType(name, value)


Pair = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
Vec2 = _named("Vec2", Annotated[Pair, _as_a_whole("two numbers [a, b]"), ListShape("vec2", "[x, y]")])
Range = _named(
    "Range", Annotated[Vec2, AfterValidator(_increasing), ListShape("range", "[low, high], high > low")]
)
Interval = _named(
    "Interval",
    Annotated[Vec2, AfterValidator(_not_reversed), ListShape("interval", "[low, high], high >= low")],
)
NodeCounts = _named(
    "NodeCounts",
    Annotated[
        list[int],
        Field(min_length=2, max_length=3),
        _as_a_whole("two or three integers [nx, ny] or [nx, ny, nz]"),
        AfterValidator(_two_nodes_per_axis),
        ListShape("counts", "[nx, ny] (3D: [nx, ny, nz]), integers >= 2"),
    ],
)
Vector = _named(
    "Vector",
    Annotated[
        list[FiniteFloat],
        Field(min_length=2, max_length=3),
        _as_a_whole("two or three numbers [x, y] or [x, y, z]"),
        ListShape("vector", "[x, y] (3D: [x, y, z])"),
    ],
)
Vec4 = _named(
    "Vec4",
    Annotated[
        list[FiniteFloat],
        Field(min_length=4, max_length=4),
        _as_a_whole("four numbers [x0, y0, x1, y1]"),
        ListShape("vec4", "[x0, y0, x1, y1]"),
    ],
)
Polygon = _named(
    "Polygon",
    Annotated[
        list[Pair],
        Field(min_length=3),
        _as_a_whole("at least three points [[x, y], ...]"),
        ListShape("polygon", "[[x, y], ...], 3 points or more"),
    ],
)
Polygons = _named(
    "Polygons",
    Annotated[
        list[Polygon],
        _as_a_whole("a list of polygons [[[x, y], ...], ...]"),
        ListShape("polygons", "[[[x, y], ...], ...], polygons of 3 points or more"),
    ],
)
Polyline = _named(
    "Polyline",
    Annotated[
        list[Pair],
        Field(min_length=2),
        _as_a_whole("at least two points [[x, y], ...]"),
        ListShape("polyline", "[[x, y], ...], 2 points or more"),
    ],
)
PolygonInSpace = _named(
    "PolygonInSpace",
    Annotated[
        list[Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]],
        Field(min_length=3),
        _as_a_whole("at least three vertices [[x, y, z], ...] (a 3D body's notch; in 2D give points)"),
        ListShape("polygon3d", "[[x, y, z], ...], 3 vertices or more"),
    ],
)
Edge = Literal["top", "bottom", "left", "right", "front", "back"]
# The faces of a box: (axis, side) of the outward normal. 'front' and 'back' bound a 3D body in z.
EDGES_2D = ("left", "right", "bottom", "top")
EDGES_3D = (*EDGES_2D, "back", "front")
Amplitude = Literal["step", "ramp"]


def Key(default: Any, unit: str, description: str, *, why: str = "", **constraints) -> Any:
    """A key of the case file: its default (... for required), SI unit ("" for a pure number),
    help text and pydantic constraints (gt, ge, le, ...); `why` explains a bound in messages."""
    return Field(
        default, description=description, json_schema_extra={"unit": unit, "why": why}, **constraints
    )


class _Table(BaseModel):
    """A TOML table: types as written (no "3" for 3, no 1 for true), no unknown keys."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, defer_build=True)


def _not_both(table: _Table, a: str, b: str):
    if getattr(table, a) is not None and getattr(table, b) is not None:
        raise _refuse(f"give either {a} or {b}, not both", a)


def _one_of(table: _Table, a: str, b: str, *at: str | int):
    """Neither key given: an error naming `at`.a (the path from the validated table)."""
    if getattr(table, a) is None and getattr(table, b) is None:
        raise _refuse(f"missing; give {a} or {b}", *at, a)


# --- sections -----------------------------------------------------------------------------------
class CaseSection(_Table):
    """The name is part of every output file's name (and of the default output folder)."""

    name: str = Key("case", "", "name used in outputs: up to 200 printable characters without / or \\")
    description: str = Key("", "", "free text")

    @field_validator("name")
    @classmethod
    def _names_files(cls, name: str) -> str:
        if (
            not name
            or name in (".", "..")
            or len(name) > 200
            or any(c in name for c in "/\\")
            or not name.isprintable()
        ):
            raise _refuse(f"{name!r} cannot name files; use up to 200 printable characters without / or \\")
        return name


class ModelSection(_Table):
    """'pd' and 'coupled' need a horizon and G0 or s0; 'coupled' needs at least one [[pd_zone]]."""

    kind: Literal["pd", "fpm", "coupled"] = Key(
        "pd",
        "",
        "PD everywhere, the Finite Point Method everywhere, or PD in the [[pd_zone]] regions and FPM elsewhere",
    )


PLATE_THICKNESS = 1.0e-3  # m, a 2D plate's thickness when the case gives none
# The most mean cell sizes a mesh body's horizon spans: PD horizons are 3 to 4 cells (Ha &
# Bobaru 2010; Peridigm's examples 3), and 20 already means some 1,300 bonds a node in 2D, 34,000
# in 3D. Past it (or below one cell) the mesh is most likely in other units than m.
MAX_HORIZON_CELLS = 20
# The strain scan of adaptive switching runs every this many front checks by default. A scan
# costs a gradient per FPM node (Model II on the 64,000-node grid: 3 ms, as much as three time
# steps; every 10 checks it added a third to the loop, every 50 some 7 %). Between scans the FPM
# zone stays elastic, so a late scan delays a switch and breaks no bond: on the Kalthoff-Winkler
# plate (a check every step of 34 ns, a scan every 1.7 us) it catches the crack that starts at
# the far edge, which the front alone misses.
SCAN_PER_CHECKS = 50


class Shape(_Table):
    """Exactly one of: a rectangle (x and y), a polygon (polygon, and holes if it has any) or a
    circle (centre and radius)."""

    x: Range | None = Key(None, "m", "rectangle: its extent [x0, x1] along x")
    y: Range | None = Key(None, "m", "rectangle: its extent [y0, y1] along y")
    polygon: Polygon | None = Key(
        None,
        "m",
        "polygon: its vertices [[x, y], ...] in order (the last joins the first); not self-crossing",
    )
    holes: Polygons | None = Key(None, "m", "polygon: the holes inside it, each [[x, y], ...]")
    centre: Vec2 | None = Key(None, "m", "circle: its centre [x, y]")
    radius: FiniteFloat | None = Key(None, "m", "circle: its radius", gt=0)

    @model_validator(mode="after")
    def _one_shape(self):
        if getattr(self, "mesh", None) is not None:
            return self  # a mesh body (GeometrySection): its own keys are checked there
        rectangle, polygon, circle = (
            self.x is not None or self.y is not None,
            self.polygon is not None or self.holes is not None,
            self.centre is not None or self.radius is not None,
        )
        if [rectangle, polygon, circle].count(True) != 1:
            raise _refuse(
                "give exactly one shape: a rectangle (x and y), a polygon (polygon, holes) or a circle "
                "(centre and radius)"
            )
        for given, needed, what in (
            ("x", "y", "a rectangle needs x and y"),
            ("y", "x", "a rectangle needs x and y"),
            ("holes", "polygon", "holes need the polygon they lie in"),
            ("centre", "radius", "a circle needs a centre and a radius (m)"),
            ("radius", "centre", "a circle needs a centre and a radius"),
        ):
            if getattr(self, given) is not None and getattr(self, needed) is None:
                raise _refuse(f"missing; {what}", needed)
        reason = shapes.invalid_reason(self)
        if reason is not None:
            key, why = reason
            raise _refuse(
                f"not a polygon: {why}; give the vertices in order around it, each once, without crossings",
                key,
            )
        return self

    @property
    def is_rectangle(self) -> bool:
        return self.x is not None


def _tables(value):
    """[[geometry.add]] entries: a single table is one entry; anything but tables is refused
    whole, naming the key."""
    if isinstance(value, dict):
        return [value]
    if not (isinstance(value, list) and all(isinstance(e, dict) for e in value)):
        raise _refuse(f"expected one or more tables of a shape, got {value!r}", error_type=SHAPE)
    return value


Shapes = Annotated[
    list[Shape],
    BeforeValidator(_tables),
    ListShape("shapes", "array of tables (below)"),
]


class GeometrySection(Shape):
    """The body: in 2D a shape (a rectangle x, y, a polygon with holes, or a circle), united with
    each [[geometry.add]] and less each [[geometry.cut]]; its nodes are the grid over its
    bounding box that lie in it. With z the 3D body is that shape extruded over [z0, z1] (a box
    x, y, z; a circle makes a cylinder along z); thickness is then z1 - z0. Or a mesh (gmsh .msh, Abaqus .inp): one node per cell, at its centroid,
    with its area x thickness (2D) or volume (3D); 2D or 3D by its cells, no shape keys with it."""

    mesh: str | None = Key(
        None,
        "",
        "mesh file (gmsh .msh or Abaqus .inp; relative to the case file's folder): the body is its "
        "cells, one node each; not with x, y, z, polygon, centre, add or cut",
    )
    scale: FiniteFloat = Key(
        1.0, "", "mesh: the factor from the mesh's length unit to m (1e-3 for a mesh drawn in mm)", gt=0
    )

    z: Range | None = Key(
        None,
        "m",
        "extent [z0, z1] along z: makes the body 3D, the shape extruded over it (leave out for a 2D plate)",
    )
    thickness: FiniteFloat | None = Key(
        None,
        "m",
        f"2D plate thickness h (node volume dx dy h; default {PLATE_THICKNESS} m); not with z",
        gt=0,
    )
    add: Shapes = Key([], "m", "2D: shapes united with the body, [[geometry.add]] (each must overlap it)")
    cut: Shapes = Key([], "m", "2D: shapes cut out of the body, [[geometry.cut]]: holes, notches of width")

    _body: Any = PrivateAttr(None)
    _mesh: Any = PrivateAttr(None)

    @property
    def dimension(self) -> int:
        if self._mesh is not None:
            return self._mesh.dim
        return 2 if self.z is None else 3

    @property
    def mesh_body(self) -> meshes.Mesh | None:
        """The cells of a mesh body (`mesh.Mesh`, lengths in m); None for a shape."""
        return self._mesh

    @property
    def outline(self):
        """2D: the body as a shapely geometry (a mesh's: the union of its cells, made when asked);
        None for a plain rectangle."""
        if self._body is None and self._mesh is not None and self._mesh.dim == 2:
            self._body = self._mesh.outline()
        return self._body

    @property
    def is_box(self) -> bool:
        """A rectangle (a box in 3D) with nothing added or cut: the grid of the bounding box."""
        return self.is_rectangle and not self.add and not self.cut

    @property
    def body(self):
        """The body as a shapely polygon; None for a plain rectangle (`is_box`)."""
        return self._body

    @property
    def z_range(self) -> list[float] | None:
        """3D: [z0, z1] of the body (geometry.z, or a 3D mesh's extent); None in 2D."""
        if self._mesh is not None and self._mesh.dim == 3:
            z = self._mesh.points[:, 2]
            return [float(z.min()), float(z.max())]
        return self.z

    @property
    def bounds(self) -> tuple[list[float], list[float]]:
        """[x0, x1], [y0, y1] of the body's bounding box (the extent of its grid)."""
        if self._mesh is not None:
            lo, hi = self._mesh.points.min(axis=0), self._mesh.points.max(axis=0)
            return [float(lo[0]), float(hi[0])], [float(lo[1]), float(hi[1])]
        if self._body is None:
            return list(self.x), list(self.y)
        x0, y0, x1, y1 = self._body.bounds
        return [x0, x1], [y0, y1]

    @model_validator(mode="after")
    def _a_body_in_one_piece(self):
        """(base ∪ add) \\ cut, refused where an add or a cut does nothing or the body falls apart;
        with z, the 3D body is that shape extruded over [z0, z1] (a circle: a cylinder along z).
        A mesh body is read (`mesh.read`)."""
        if self.mesh is not None:
            return self._read_mesh()
        if self.is_box:
            return self
        import shapely.errors

        try:
            self._body = self._combined()
        except shapely.errors.GEOSException as e:
            # Coordinates far beyond any body (1e300 m) can defeat the geometry engine.
            raise _refuse(f"the shapes cannot be combined ({e}); check their coordinates (m)") from None
        return self

    def _read_mesh(self):
        given = [
            k
            for k in ("x", "y", "z", "polygon", "holes", "centre", "radius", "add", "cut")
            if getattr(self, k)
        ]
        if given:
            raise _refuse(
                f"give either a mesh or shape keys ({', '.join(given)}), not both: a mesh body is its cells",
                "mesh",
            )
        try:
            self._mesh = meshes.read(self.mesh, self.scale)
        except meshes.MeshError as e:
            raise _refuse(str(e), "mesh") from None
        if self._mesh.dim == 3 and self.thickness is not None:
            raise _refuse("a 3D mesh's thickness is its own; remove the key", "thickness")
        return self

    def _combined(self):
        body = shapes.primitive(self)
        for k, entry in enumerate(self.add):
            united = body.union(shapes.primitive(entry))
            if united.geom_type != "Polygon":
                raise _refuse(
                    f"does not overlap the body (it lies at {shapes.where(shapes.primitive(entry))}); a body "
                    "in two pieces would be two bodies with no bond between them: move it onto the body",
                    "add",
                    k,
                )
            body = united
        for k, entry in enumerate(self.cut):
            shape = shapes.primitive(entry)
            if body.intersection(shape).area == 0:
                raise _refuse(
                    f"does not overlap the body (it lies at {shapes.where(shape)}); move it onto the body "
                    "or remove it",
                    "cut",
                    k,
                )
            rest = body.difference(shape)
            if rest.is_empty:
                raise _refuse("cuts away the whole body; make it smaller", "cut", k)
            if rest.geom_type != "Polygon":
                raise _refuse(
                    "cuts the body in pieces, which would share no bond; make it stop inside the body "
                    "(a crack through it is a [[notch]])",
                    "cut",
                    k,
                )
            body = rest
        return body


class DiscretizationSection(_Table):
    """Give spacing or nodes, not both (neither for a mesh body); with PD, give horizon or
    horizon_factor, not both (on a mesh the factor counts mean cell sizes: sqrt of the mean cell
    area in 2D, cbrt of the mean cell volume in 3D)."""

    spacing: FiniteFloat | None = Key(
        None, "m", "grid spacing dx = dy (= dz) (give this or nodes; not with geometry.mesh)", gt=0
    )
    nodes: NodeCounts | None = Key(None, "", "nodes along x and y, and z in 3D (give this or spacing)")
    centring: Literal["cell", "vertex"] = Key("cell", "", "nodes at cell centres or on cell vertices")
    horizon: FiniteFloat | None = Key(None, "m", "horizon delta (give this or horizon_factor)", gt=0)
    horizon_factor: FiniteFloat | None = Key(
        None, "", "m = delta / dx, the horizon in grid spacings (give this or horizon)", gt=0
    )
    bonds_past_horizon: bool = Key(
        True,
        "",
        "PD bonds up to delta + dx/2, those past delta weighted by the linear partial-volume rule "
        "(Ha & Bobaru 2010); false: none longer than delta, the bond set of LAMMPS PERI (whose "
        "neighbour list stops at its cut-off delta), for side-by-side comparisons",
    )
    surface_correction: Literal["none", "energy"] = Key(
        "none",
        "",
        "PD surface correction: 'energy' scales each bond so that every node's energy density of "
        "a uniaxial strain along each axis approaches the classical one, which the nodes near a "
        "free surface lack (Madenci & Oterkus 2014, sec. 4.3); the critical stretch is kept",
    )

    @model_validator(mode="after")
    def _one_grid_and_horizon(self):
        _not_both(self, "spacing", "nodes")
        _not_both(self, "horizon", "horizon_factor")
        return self


class MaterialSection(_Table):
    """PD (model.kind 'pd' or 'coupled') needs G0 or s0, not both; in 2D plane stress and
    nu = 1/3, in 3D nu = 1/4 (the default there)."""

    model: Literal["pmb", "bilinear"] = Key(
        "pmb",
        "",
        "bond law of the PD nodes: 'pmb' (prototype microelastic brittle: linear, breaks at s0; "
        "Silling & Askari 2005) or 'bilinear' (linear to s0 / softening_ratio, then softening "
        "linearly to zero at s0, with the same fracture energy G0; quasi-brittle materials)",
    )
    softening_ratio: FiniteFloat = Key(
        4.0,
        "",
        "bilinear bond: s0 / s_e, the critical stretch over the elastic limit (1 is the PMB bond)",
        ge=1.0,
        why="(the elastic limit cannot lie past the critical stretch)",
    )
    E: FiniteFloat = Key(..., "Pa", "Young's modulus", gt=0)
    nu: FiniteFloat = Key(
        1.0 / 3.0,
        "",
        "Poisson ratio; bond-based PD fixes it to 1/3 in plane stress and 1/4 in 3D (the 3D "
        "default), FPM takes any in (-1, 0.5)",
        gt=-1.0,
        lt=0.5,
        why="for a stable elastic solid",
    )
    density: FiniteFloat = Key(..., "kg/m^3", "mass density", gt=0)
    G0: FiniteFloat | None = Key(None, "J/m^2", "fracture energy (PD: give this or s0)", gt=0)
    s0: FiniteFloat | None = Key(None, "", "critical stretch (PD: give this or G0)", gt=0)
    plane: Literal["stress", "strain"] | None = Key(
        None, "", "2D assumption (default 'stress'; PD: stress only); not in 3D"
    )

    @model_validator(mode="after")
    def _one_fracture_parameter(self):
        _not_both(self, "G0", "s0")
        return self


class PlacedMaterial(MaterialSection):
    """A further material: every [[material]] entry after the first (the body's) takes the nodes
    of its region, a later entry those of an earlier one where their regions overlap. The keys
    are those of [material], with the first entry's `plane`. A PD bond between two materials is
    two springs in series, each half of the bond in its own material: micromodulus 2 c1 c2 /
    (c1 + c2), broken when either half reaches its own critical stretch (the engine's
    material::interface; docs/theory.md). FPM clouds stop at an interface, whose layer of nodes
    collocates the continuity of the traction (fpm::interface)."""

    name: str = Key("", "", "what the material is called in outputs (default: material N)")
    x: Interval | None = Key(None, "m", "[x0, x1] of its box (inclusive; either may be left out)")
    y: Interval | None = Key(None, "m", "[y0, y1] of its box (inclusive)")
    z: Interval | None = Key(None, "m", "3D: [z0, z1] of its box (inclusive)")
    group: str | None = Key(
        None, "", "mesh body: the physical group (gmsh) or element set (Abaqus) of its cells"
    )

    @model_validator(mode="after")
    def _has_a_region(self):
        if self.group is not None and any(getattr(self, a) is not None for a in "xyz"):
            raise _refuse("give either a group or a box (x, y, z), not both", "group")
        if self.group is None and all(getattr(self, a) is None for a in "xyz"):
            raise _refuse("needs a region: x = [x0, x1] and/or y = [y0, y1] (z in 3D), or a group", "x")
        if self.plane is not None:
            raise _refuse("every material takes the first [[material]]'s plane; remove the key", "plane")
        return self

    @property
    def region(self) -> Region:
        return Region(x=self.x, y=self.y, z=self.z, group=self.group)


# Default FPM cloud sizes: 13 nodes in 2D; in 3D the engine's (peripoint_core::fpm
# DEFAULT_CLOUD_SIZE_3D, whose doc gives the conditioning behind it). On a 2D mesh's cell
# centroids, irregular, 20: the Lamé ring on a Delaunay triangle mesh is 3.9 % and 2.0 % off
# at 10 and 20 cells per bore radius with 13-node clouds, 1.5 % and 0.45 % with 20 (the rigid
# motion left out; docs/theory.md "Curved boundaries").
CLOUD_SIZE_2D, CLOUD_SIZE_3D, CLOUD_SIZE_MESH_2D = 13, _core.DEFAULT_CLOUD_SIZE_3D, 20


class FpmSection(_Table):
    """Finite Point Method clouds and their weight function."""

    cloud_size: int | None = Key(
        None,
        "",
        f"nodes per FPM cloud (nearest visible nodes, ties kept; default {CLOUD_SIZE_2D} in 2D, 9 to 13 "
        f"advised, {CLOUD_SIZE_MESH_2D} on a 2D mesh's irregular cells; {CLOUD_SIZE_3D} in 3D, the "
        "3 x 3 x 3 neighbourhood, at least 10 there)",
        ge=6,
        why="for a quadratic fit",
    )
    q: FiniteFloat = Key(
        1.1,
        "",
        "weight support r = q x the distance of the farthest cloud node",
        ge=1.0,
        why="so that the support reaches the farthest cloud node",
    )
    beta: FiniteFloat = Key(0.25, "", "Gaussian width c = beta x r", gt=0, why="as a fraction of the support")
    boundary: Literal["collocation", "fic"] = Key(
        "collocation",
        "",
        "traction boundary rows: massless collocation (stable) or the FIC equation of motion",
    )


class SwitchingSection(_Table):
    """Adaptive switching needs model.kind = 'coupled'."""

    enabled: bool = Key(
        False, "", "adaptive switching: FPM nodes turn PD ahead of the crack (model.kind = 'coupled')"
    )
    chi: FiniteFloat = Key(
        0.6,
        "",
        "trigger at measure >= chi x s0",
        ge=0.0,
        le=1.0,
        why="as a fraction of the critical stretch",
    )
    measure: Literal["stretch", "relative_displacement"] = Key(
        "stretch",
        "",
        "pair measure: bond stretch (rotation invariant) or the literal relative displacement",
    )
    buffer: FiniteFloat | None = Key(
        None,
        "m",
        "FPM nodes within this distance of a trigger pair's end (or a late-switched node) switch with it "
        "(default: 1 grid spacing; 0 to the horizon)",
        ge=0.0,
    )
    check_every: int | None = Key(
        None,
        "",
        "steps between checks of the front (default: the steps a crack at the Rayleigh speed needs for "
        "half a grid spacing, at least 1; bonds that break towards FPM nodes are caught every step)",
        ge=1,
    )
    scan_every: int | None = Key(
        None,
        "",
        "steps between scans of the strain at every FPM node off the front, which catch a crack that "
        f"starts away from the PD zone (default: {SCAN_PER_CHECKS} x check_every; 0: never)",
        ge=0,
    )


class TimeSection(_Table):
    """Needed for dynamic runs, with end or steps (not both)."""

    dt: FiniteFloat | None = Key(None, "s", "time step (default: safety_factor x stable step)", gt=0)
    safety_factor: FiniteFloat = Key(
        0.8,
        "",
        "fraction of the stable step used when dt is not given",
        gt=0.0,
        le=1.0,
        why="as a fraction of the stable step",
    )
    end: FiniteFloat | None = Key(None, "s", "end time, at least one time step (give this or steps)", gt=0)
    steps: int | None = Key(None, "", "number of steps (give this or end)", gt=0)
    damping: FiniteFloat = Key(0.0, "1/s", "mass-proportional damping a -= damping v (0: none)", ge=0.0)

    @model_validator(mode="after")
    def _one_duration(self):
        _not_both(self, "end", "steps")
        return self


class OutputSection(_Table):
    """What a run writes, and how the crack is measured."""

    frames: int = Key(50, "", "VTU frames written over the run (plus t = 0)", gt=0)
    every: int | None = Key(None, "", "steps between VTU frames (overrides frames)", gt=0)
    vtu: bool = Key(True, "", "write the ParaView series")
    damage_png: bool = Key(True, "", "write damage.png")
    energy_every: int = Key(20, "", "steps between energy samples (energy.csv)", gt=0)
    tip_every: int = Key(10, "", "steps between crack-tip samples (crack_tip.csv)", gt=0)
    damage_threshold: FiniteFloat = Key(
        0.35,
        "",
        "damage above which a node counts as cracked",
        gt=0.0,
        lt=1.0,
        why="as a fraction of broken bonds",
    )
    min_branch_length: FiniteFloat | None = Key(
        None, "m", "shortest branch counted (default 2 x horizon)", gt=0
    )
    checkpoint_every: int | None = Key(
        None,
        "",
        "steps between checkpoints (checkpoint.npz, the complete state to restart from; none by default)",
        gt=0,
    )
    crack_angle_window: Range | None = Key(
        None,
        "m",
        "[r0, r1]: measure the angle of the crack grown from each notch tip on the crack nodes at "
        "r0 to r1 from it (summary.json crack_angles_deg; none by default; PD with a [[notch]])",
    )

    @field_validator("crack_angle_window")
    @classmethod
    def _window_from_the_tip(cls, window):
        if window is not None and not window[0] >= 0.0:
            raise _refuse(f"{window} starts before the tip; give [r0, r1] with 0 <= r0 < r1 (m)")
        return window


class RunSection(_Table):
    """A static solve needs model.kind 'fpm' or 'coupled' and takes displacements only."""

    kind: Literal["dynamic", "static"] = Key(
        "dynamic", "", "explicit dynamics, or an elastostatic solve (FPM or coupled; PD bonds linearised)"
    )
    threads: int = Key(0, "", "worker threads (0: all cores)", ge=0, why="(0 uses every core)")
    breaking: bool = Key(True, "", "false: bonds never break (elastic run)")
    progress: bool = Key(True, "", "show a progress bar on a terminal")


# --- [[array]] entries --------------------------------------------------------------------------
class Notch(_Table):
    """A segment (start, end) or a polyline (points), inside the body; bonds across it start
    broken. In 3D the notch is the planar surface over it from z0 to z1: through the thickness,
    or stopping inside the body; or a planar polygon of any outline (polygon: a penny, a
    triangle, an L), embedded in the body or reaching its surface."""

    start: Vec2 | None = Key(None, "m", "first end of the segment (or give points)")
    end: Vec2 | None = Key(None, "m", "second end, at the crack tip")
    points: Polyline | None = Key(
        None, "m", "a polyline [[x, y], ...] instead of start and end, its last point at the crack tip"
    )
    z: Interval | None = Key(None, "m", "3D: the notch's extent [z0, z1] (default: the whole thickness)")
    polygon: PolygonInSpace | None = Key(
        None,
        "m",
        "3D: a planar polygon [[x, y, z], ...] instead of start and end or points, without z: the "
        f"notch is the region it encloses (vertices in one plane to {shapes.PLANAR_TOLERANCE:g} of its "
        "size, edges not crossing, at least partly inside the body's box); its last vertex is the crack "
        "tip, the crack tracked from there away from the mean of its vertices",
    )

    @model_validator(mode="after")
    def _has_length(self):
        if self.polygon is not None:
            return self._is_a_planar_polygon()
        if self.points is not None:
            if self.start is not None or self.end is not None:
                raise _refuse("give either points or start and end, not both", "points")
            for k, (a, b) in enumerate(itertools.pairwise(self.points)):
                if a == b:
                    raise _refuse(f"points {k} and {k + 1} coincide; each segment needs a length", "points")
            return self
        _one_of(self, "start", "points")
        for key in ("start", "end"):
            if getattr(self, key) is None:
                raise _refuse(f"missing ({type(self).model_fields[key].description}, in m)", key)
        if self.start == self.end:
            raise _refuse("start and end coincide; a notch needs a length")
        return self

    def _is_a_planar_polygon(self):
        """A polygon alone (its vertices place it, z too), with an area in one plane and an
        outline that does not cross itself."""
        if self.z is not None:
            raise _refuse("a polygon's vertices place it in z; remove z", "polygon")
        other = [k for k in ("start", "end", "points") if getattr(self, k) is not None]
        if other:
            raise _refuse(f"give either polygon or {' and '.join(other)}, not both", "polygon")
        v = self.polygon
        for k in range(len(v)):
            j = (k + 1) % len(v)
            if v[k] == v[j]:
                raise _refuse(f"vertices {k} and {j} coincide at {v[k]}; give each vertex once", "polygon")
        try:
            plane = self.plane
        except ValueError as e:
            raise _refuse(f"{e}; give the vertices in m", "polygon") from None
        k, off = plane.off_plane()
        if off > shapes.PLANAR_TOLERANCE * plane.size:
            raise _refuse(
                f"not planar: vertex {k} {v[k]} lies {off:.3g} m off the plane that fits the vertices "
                f"best, more than {shapes.PLANAR_TOLERANCE:g} of the polygon's size; put the vertices in "
                "one plane",
                "polygon",
            )
        if not np.ptp(plane.outline[:, 1]) > 1e-9 * plane.size:
            raise _refuse("its vertices lie on one line (no area); give a polygon with an area", "polygon")
        if not plane.is_simple():
            raise _refuse(
                "its edges cross each other; list the vertices in order around the outline (no bow-tie)",
                "polygon",
            )
        return self

    @property
    def plane(self) -> shapes.PlanarPolygon | None:
        """A polygon notch in its plane; None for a segment or a polyline."""
        return shapes.PlanarPolygon(self.polygon) if self.polygon is not None else None

    @property
    def vertices(self) -> list[list[float]]:
        """The notch's points in order, the crack tip last: [x, y] each (a polygon's [x, y, z])."""
        if self.polygon is not None:
            return self.polygon
        return self.points if self.points is not None else [self.start, self.end]

    @property
    def segments(self) -> list[tuple[float, float, float, float]]:
        """Its segments (x0, y0, x1, y1), one engine notch each; none for a polygon (one engine
        polygon of its own)."""
        if self.polygon is not None:
            return []
        v = self.vertices
        return [(*a, *b) for a, b in itertools.pairwise(v)]

    # The crack is read in the (x, y) plane (in 3D on each column's largest damage through the
    # thickness), where a notch is what it looks like seen along z.
    @property
    def trace(self) -> list[tuple[float, float, float, float]]:
        """Its segments (x0, y0, x1, y1) seen along z: its own; a polygon's edges, the closing
        one last."""
        if self.polygon is None:
            return self.segments
        v = self.polygon
        return [(a[0], a[1], b[0], b[1]) for a, b in zip(v, v[1:] + v[:1])]

    @property
    def outline(self) -> list[list[float]] | None:
        """A polygon's outline seen along z ([x, y] of each vertex), whose inside is notch and
        not crack; None for a segment or a polyline."""
        return None if self.polygon is None else [p[:2] for p in self.polygon]

    @property
    def tip_segment(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) seen along z: it ends at the crack tip and points the way the crack
        grows from there. The last segment; for a polygon, from the mean of its vertices to its
        last vertex (+x where the two coincide seen along z, as for a polygon seen edge-on)."""
        if self.polygon is None:
            return self.segments[-1]
        x1, y1 = self.polygon[-1][:2]
        x0, y0 = np.mean(np.asarray(self.polygon)[:, :2], axis=0)
        if not math.hypot(x1 - x0, y1 - y0) > 1e-9 * self.plane.size:
            x0, y0 = x1 - self.plane.size, y1
        return (float(x0), float(y0), x1, y1)


GROUP_HELP = (
    "mesh body: a physical group (gmsh) or element or node set (Abaqus): its cells, or the cells "
    "along its boundary lines (faces in 3D) or nodes"
)


class Region(_Table):
    """A region: a rectangle x, y (a box x, y, z in 3D; any may be left out), the rows at an
    edge (a face in 3D), or a mesh body's physical group; one of them. It must select at least
    one node."""

    x: Interval | None = Key(None, "m", "[x0, x1] of a rectangle (inclusive; x0 = x1 selects a line)")
    y: Interval | None = Key(None, "m", "[y0, y1] of a rectangle (inclusive; y0 = y1 selects a line)")
    z: Interval | None = Key(None, "m", "3D: [z0, z1] of a box (inclusive)")
    edge: Edge | None = Key(
        None, "", "nodes of the outermost rows at that edge ('front': z = z1, 'back': z = z0; 3D only)"
    )
    rows: int = Key(1, "", "how many rows from the edge", ge=1)
    group: str | None = Key(None, "", GROUP_HELP)

    @model_validator(mode="after")
    def _one_region(self):
        box = self.x is not None or self.y is not None or self.z is not None
        if self.group is not None and (box or self.edge is not None):
            raise _refuse("give either a group or a rectangle (x, y) or an edge, not more", "group")
        if self.group is not None:
            return self
        if box and self.edge is not None:
            raise _refuse("give either a rectangle (x, y) or an edge, not both")
        if not box and self.edge is None:
            raise _refuse("needs a region: x = [x0, x1] and/or y = [y0, y1], or edge = 'top' ...")
        return self


class _Ramped(_Table):
    """A load with `amplitude` and `rise_time` keys (declared by each load): a ramp needs its
    rise time."""

    @model_validator(mode="after")
    def _ramp_has_rise_time(self):
        if self.amplitude == "ramp" and self.rise_time is None:
            raise _refuse("needed with amplitude = 'ramp' (in s)", "rise_time")
        return self


class Traction(_Ramped):
    """A traction acts on boundary nodes: an edge, or a rectangle of nodes on one edge; on a mesh
    body a physical group of boundary lines (faces in 3D), as the body force t x (the length,
    in 3D the area, of each cell's sides in the group) / (the cell's area, in 3D volume) on the
    cells along it. A ramp needs its rise time."""

    edge: Edge | None = Key(None, "", "loaded edge or face (or give a rectangle of boundary nodes)")
    group: str | None = Key(
        None,
        "",
        "mesh body: the physical group (gmsh) or node set (Abaqus) of the loaded boundary lines "
        "(faces in 3D)",
    )
    x: Interval | None = Key(None, "m", "limits the loaded nodes to x0 <= x <= x1")
    y: Interval | None = Key(None, "m", "limits the loaded nodes to y0 <= y <= y1")
    z: Interval | None = Key(None, "m", "3D: limits the loaded nodes to z0 <= z <= z1")
    value: Vector | None = Key(
        None,
        "Pa",
        "traction vector (give this or pressure); applied as b = t/h on the outer row, h its spacing "
        "normal to the edge (mesh group: b = t L / A per cell, L its sides' length in the group, A "
        "its area)",
    )
    pressure: FiniteFloat | None = Key(
        None,
        "Pa",
        "normal pressure instead of a vector, t = -p n with n the boundary's outward normal at each "
        "node (p > 0 pushes into the body; a hole's edge under internal pressure): FPM boundary "
        "faces, and PD rows of an edge",
    )
    amplitude: Amplitude = Key("step", "", "time history")
    rise_time: FiniteFloat | None = Key(None, "s", "ramp duration (amplitude = 'ramp')", gt=0)

    @model_validator(mode="after")
    def _value_or_pressure(self):
        if (self.value is None) == (self.pressure is None):
            raise _refuse("give a traction vector value = [tx, ty] or a pressure (Pa), one of them", "value")
        return self

    @model_validator(mode="after")
    def _has_nodes(self):
        box = self.edge is not None or self.x is not None or self.y is not None or self.z is not None
        if self.group is not None and box:
            raise _refuse("give either a group or an edge and rectangle (x, y), not both", "group")
        if self.group is None and not box:
            raise _refuse("needs edge = 'top' ... or a rectangle x, y of boundary nodes")
        return self


class BodyForce(Region, _Ramped):
    """A body force on a region (a rectangle or the rows at an edge). A ramp needs its rise time."""

    value: Vector = Key(..., "N/m^3", "body force density")
    amplitude: Amplitude = Key("step", "", "time history")
    rise_time: FiniteFloat | None = Key(None, "s", "ramp duration (amplitude = 'ramp')", gt=0)


class Constraint(Region):
    """Prescribed motion of a region: a displacement or a velocity (not both; a static solve
    takes displacements only)."""

    component: Literal["x", "y", "z", "both", "all"] = Key(
        "both", "", "which displacement components ('both': x and y, 2D; 'all': every one)"
    )
    displacement: FiniteFloat | None = Key(None, "m", "held displacement (give this or velocity)")
    velocity: FiniteFloat | None = Key(None, "m/s", "prescribed velocity (give this or displacement)")

    @model_validator(mode="after")
    def _one_motion(self):
        _not_both(self, "displacement", "velocity")
        _one_of(self, "displacement", "velocity")
        return self


class PdZone(_Table):
    """Exactly one of: a rectangle (x, y; either may be left out), a polygon, or a segment with
    a distance. Used with model.kind = 'coupled' only."""

    x: Interval | None = Key(None, "m", "[x0, x1] of a rectangle (inclusive)")
    y: Interval | None = Key(None, "m", "[y0, y1] of a rectangle (inclusive)")
    z: Interval | None = Key(
        None, "m", "3D: [z0, z1] of the zone (a box, or a prism over the polygon or band)"
    )
    polygon: Polygon | None = Key(None, "m", "[[x, y], ...] vertices of a polygon (nodes inside it)")
    segment: Vec4 | None = Key(None, "m", "[x0, y0, x1, y1]: nodes within `distance` of this segment")
    distance: FiniteFloat | None = Key(None, "m", "half-width of the band around `segment`", gt=0)

    @model_validator(mode="after")
    def _one_shape(self):
        shapes = self.polygon is not None, self.segment is not None
        rectangle = self.x is not None or self.y is not None or (self.z is not None and not any(shapes))
        if [rectangle, *shapes].count(True) != 1:
            raise _refuse("give exactly one of a rectangle (x, y), a polygon, or a segment with a distance")
        if self.segment is not None and self.distance is None:
            raise _refuse("needed with segment, a positive length in m", "distance")
        return self


class InitialVelocity(Region):
    """The velocity of a region's nodes at t = 0."""

    value: Vector = Key(..., "m/s", "initial velocity")


def _fits(entry: _Table, dim: int, table: str, k: int):
    """One [[table]] entry fits a body of dimension `dim` (`Case._fits_the_dimension`)."""
    if dim == 2:
        if getattr(entry, "z", None) is not None:
            raise _refuse("a z extent needs a 3D body (geometry.z); remove it", table, k, "z")
        if getattr(entry, "edge", None) in ("front", "back"):
            raise _refuse(
                f"'{entry.edge}' is a face of a 3D body (geometry.z); use 'top', 'bottom', 'left' or 'right'",
                table,
                k,
                "edge",
            )
    value = getattr(entry, "value", None)
    if value is not None and len(value) != dim:
        shown = "[x, y, z]" if dim == 3 else "[x, y]"
        raise _refuse(f"a {dim}D body takes {dim} components {shown}, got {value}", table, k, "value")
    component = getattr(entry, "component", None)
    if dim == 2 and component == "z":
        raise _refuse("a 2D body has components 'x', 'y', 'both'", table, k, "component")
    if dim == 3 and component == "both":
        raise _refuse("ambiguous in 3D; give 'x', 'y', 'z' or 'all'", table, k, "component")


def _split_materials(raw: dict) -> dict:
    """[[material]] entries: the first is the body's (`material`), the others `more_materials`."""
    entries = raw["material"]
    if not entries or not all(isinstance(e, dict) for e in entries):
        raise _refuse("give [material] or [[material]] tables", "material")
    first, *more = entries
    placed = [k for k in ("x", "y", "z", "group", "name") if k in first]
    if placed:
        raise _refuse(
            f"the first [[material]] is the body's and takes no region; remove {placed[0]} or "
            "put this entry after the body's",
            "material",
            0,
            placed[0],
        )
    if "more_materials" in raw:
        raise _refuse("give the further materials as [[material]] entries only", "more_materials")
    return {**raw, "material": first, "more_materials": more}


def _one_or_more(value):
    # A single [notch] table is one entry of [[notch]].
    return [value] if isinstance(value, dict) else value


def Section(model: type[_Table], description: str, required: bool = False) -> Any:
    """A [section] of the case: required, or all defaults when left out."""
    if required:
        return Field(..., description=description)
    return Field(default_factory=model, description=description)


def Entries(description: str) -> Any:
    """An [[array]] of the case: none by default."""
    return Field(default_factory=list, description=description)


Entry = TypeVar("Entry", bound=_Table)
OneOrMore = Annotated[list[Entry], BeforeValidator(_one_or_more)]


# --- the case -----------------------------------------------------------------------------------
class Case(_Table):
    """A validated case, every default filled in (SI units). Typed access: `case.time.dt`;
    `case["time"]["dt"]` and `case.data` read the same values as plain dicts and lists."""

    case: CaseSection = Section(CaseSection, "the case's name and description")
    model: ModelSection = Section(ModelSection, "which method models the body")
    geometry: GeometrySection = Section(GeometrySection, "the body", required=True)
    discretization: DiscretizationSection = Section(
        DiscretizationSection, "the node grid and the PD horizon", required=True
    )
    material: MaterialSection = Section(
        MaterialSection,
        "the elastic and fracture properties of the body (the first [[material]] entry when there are several)",
        required=True,
    )
    more_materials: list[PlacedMaterial] = Entries(
        "further materials, each on a region: the [[material]] entries after the first (written "
        "as [[material]] in a case file)"
    )
    fpm: FpmSection = Section(FpmSection, "Finite Point Method parameters (model.kind 'fpm' or 'coupled')")
    switching: SwitchingSection = Section(SwitchingSection, "adaptive switching FPM -> PD (coupled bodies)")
    time: TimeSection = Section(TimeSection, "time stepping")
    output: OutputSection = Section(OutputSection, "output files and crack measurement")
    run: RunSection = Section(RunSection, "analysis kind and run options")
    notch: OneOrMore[Notch] = Entries(
        "pre-notches: segments and polylines (3D: the planes over them, or planar polygons) across "
        "which bonds start broken"
    )
    no_fail: OneOrMore[Region] = Entries("regions whose bonds never break (e.g. the loaded rows)")
    traction: OneOrMore[Traction] = Entries("tractions on boundary nodes")
    body_force: OneOrMore[BodyForce] = Entries("body forces on regions")
    constraint: OneOrMore[Constraint] = Entries("prescribed displacements or velocities")
    pd_zone: OneOrMore[PdZone] = Entries("where a coupled body is PD (model.kind = 'coupled')")
    initial_velocity: OneOrMore[InitialVelocity] = Entries("initial velocities of regions")

    _source: Path | None = PrivateAttr(None)
    _data: dict = PrivateAttr()

    def model_post_init(self, context: Any):
        self._data = self.model_dump()
        # As a case file writes them: the body's material and the further ones, one array.
        more = self._data.pop("more_materials")
        if more:
            self._data["material"] = [self._data["material"], *more]
        self._source = (context or {}).get("source")

    @property
    def data(self) -> dict:
        """Every section as plain dicts and lists (what provenance writes and checkpoints compare)."""
        return self._data

    @property
    def source(self) -> Path | None:
        return self._source

    @property
    def name(self) -> str:
        return self.case.name

    @property
    def materials(self) -> list[MaterialSection]:
        """Every material, the body's first."""
        return [self.material, *self.more_materials]

    def __getitem__(self, section: str):
        return self._data[section]

    @model_validator(mode="before")
    @classmethod
    def _defaults_of_the_dimension(cls, raw, info: ValidationInfo):
        """Defaults that depend on the dimension, filled in before validation so that the
        resolved case shows them: a 2D plate's thickness; a 3D body's nu = 1/4 (bond-based PD in
        3D) and constraints on every component."""
        if isinstance(raw, dict) and isinstance(raw.get("material"), list):
            raw = _split_materials(raw)
        geometry = raw.get("geometry") if isinstance(raw, dict) else None
        if not isinstance(geometry, dict):
            return raw
        raw = dict(raw)
        three_d = "z" in geometry
        if isinstance(geometry.get("mesh"), str):
            # The mesh file relative to the case file's folder, made absolute so that the
            # resolved case (outputs, checkpoints) finds it from anywhere; its cells say 2D or 3D.
            source = (info.context or {}).get("source")
            path = Path(geometry["mesh"]).expanduser()
            if not path.is_absolute():
                path = (Path(source).parent if source is not None else Path()) / path
            geometry = raw["geometry"] = {**geometry, "mesh": str(path.absolute())}
            try:
                three_d = meshes.read(path.absolute()).dim == 3
            except meshes.MeshError as e:
                raise _refuse(str(e), "geometry", "mesh") from None
        fpm = raw.get("fpm", {})
        if isinstance(fpm, dict) and "cloud_size" not in fpm:
            plane = CLOUD_SIZE_MESH_2D if isinstance(geometry.get("mesh"), str) else CLOUD_SIZE_2D
            raw["fpm"] = {**fpm, "cloud_size": CLOUD_SIZE_3D if three_d else plane}
        if not three_d:
            if "thickness" not in geometry:
                raw["geometry"] = {**geometry, "thickness": PLATE_THICKNESS}
            if isinstance(raw.get("material"), dict) and "plane" not in raw["material"]:
                raw["material"] = {**raw["material"], "plane": "stress"}
            return raw
        if isinstance(raw.get("material"), dict) and "nu" not in raw["material"]:
            raw["material"] = {**raw["material"], "nu": 0.25}
        if isinstance(raw.get("more_materials"), list):
            raw["more_materials"] = [
                {**m, "nu": 0.25} if isinstance(m, dict) and "nu" not in m else m
                for m in raw["more_materials"]
            ]
        constraints = raw.get("constraint")
        if isinstance(constraints, (dict, list)):
            entries = [constraints] if isinstance(constraints, dict) else constraints
            raw["constraint"] = [
                {**c, "component": "all"} if isinstance(c, dict) and "component" not in c else c
                for c in entries
            ]
        return raw

    @model_validator(mode="after")
    def _nodes_given(self):
        """A grid needs spacing or nodes; a mesh body has its nodes and takes neither."""
        if self.geometry.mesh_body is None:
            _one_of(self.discretization, "spacing", "nodes", "discretization")
            return self
        for key in ("spacing", "nodes"):
            if getattr(self.discretization, key) is not None:
                raise _refuse(
                    "a mesh body's nodes are its cells (geometry.mesh); remove the key",
                    "discretization",
                    key,
                )
        return self

    @model_validator(mode="after")
    def _fits_the_dimension(self):
        """Keys of the other dimension: z keys, 'front'/'back' and 'z' components need a 3D
        body (geometry.z); a 3D body takes three numbers per vector and no 2D-only key."""
        dim, g = self.geometry.dimension, self.geometry
        if dim == 3:
            if g.thickness is not None:
                raise _refuse(
                    "a 3D body's thickness is z1 - z0 of geometry.z; remove the key", "geometry", "thickness"
                )
            if self.material.plane is not None:
                raise _refuse("a 2D assumption; remove the key for a 3D body", "material", "plane")
            if self.model.kind != "pd" and self.fpm.cloud_size < 10:
                raise _refuse(
                    f"a quadratic fit in 3D needs at least 10 nodes, got {self.fpm.cloud_size}; the "
                    f"default is {CLOUD_SIZE_3D}",
                    "fpm",
                    "cloud_size",
                )
        nodes = self.discretization.nodes
        if nodes is not None and len(nodes) != dim:
            shown = "[nx, ny, nz]" if dim == 3 else "[nx, ny]"
            raise _refuse(
                f"a {dim}D body takes {dim} node counts {shown}, got {nodes}", "discretization", "nodes"
            )
        for table in (
            "more_materials",
            "notch",
            "no_fail",
            "traction",
            "body_force",
            "constraint",
            "initial_velocity",
            "pd_zone",
        ):
            for k, entry in enumerate(getattr(self, table)):
                _fits(entry, dim, table, k)
        return self

    @model_validator(mode="after")
    def _time_given(self):
        static = self.run.kind == "static"
        if not static and "time" not in self.model_fields_set:
            raise _refuse("missing section [time]", "time")
        if not static:
            _one_of(self.time, "end", "steps", "time")
        return self

    @model_validator(mode="after")
    def _pd_needs(self):
        if self.model.kind == "fpm":
            return self
        m = self.material
        _one_of(self.discretization, "horizon", "horizon_factor", "discretization")
        several = len(self.materials) > 1
        for k, mk in enumerate(self.materials):
            at = ("material", k) if several else ("material",)
            _one_of(mk, "G0", "s0", *at)
            if self.geometry.dimension == 3 and abs(mk.nu - 0.25) > 1e-6:
                raise _refuse(
                    f"bond-based PD in 3D has nu = 1/4, got {mk.nu}; remove the key or set nu = 0.25",
                    *at,
                    "nu",
                )
            if self.geometry.dimension == 2 and abs(mk.nu - 1.0 / 3.0) > 1e-6:
                raise _refuse(
                    f"bond-based PD in plane stress has nu = 1/3, got {mk.nu}; "
                    "remove the key or set nu = 0.3333333333333333",
                    *at,
                    "nu",
                )
            if several and mk.model != "pmb":
                raise _refuse(
                    "bonds between two materials are PMB bonds (two springs in series); set model = 'pmb' "
                    "in every [[material]]",
                    *at,
                    "model",
                )
        if several and self.discretization.surface_correction != "none":
            raise _refuse(
                "the surface correction is for a body of one material; set it to 'none'",
                "discretization",
                "surface_correction",
            )
        if m.plane != "stress" and self.geometry.dimension == 2:
            raise _refuse(
                "bond-based PD is implemented for plane stress only; set plane = 'stress'",
                "material",
                "plane",
            )
        if self.model.kind == "pd" and self.run.kind == "static":
            raise _refuse(
                "static solves need model.kind = 'fpm' or 'coupled' (PD alone runs dynamic)", "run", "kind"
            )
        return self

    @model_validator(mode="after")
    def _zones_fit_the_model(self):
        coupled = self.model.kind == "coupled"
        if coupled and not self.pd_zone:
            raise _refuse(
                "a coupled body needs at least one [[pd_zone]] region where nodes are PD", "pd_zone"
            )
        if self.switching.enabled and not coupled:
            raise _refuse(
                "needs model.kind = 'coupled' (an initial [[pd_zone]] and FPM elsewhere)",
                "switching",
                "enabled",
            )
        if not coupled and self.pd_zone:
            raise _refuse(
                "only used with model.kind = 'coupled'; remove it or set kind = 'coupled'", "pd_zone"
            )
        return self

    @model_validator(mode="after")
    def _groups_fit_the_body(self):
        """Physical groups need a mesh body and must be in it; a mesh body has no rows at an
        edge, and a traction on it acts on a group of boundary sides (`mesh.boundary_measure`)."""
        mesh = self.geometry.mesh_body
        for table in ("traction", "no_fail", "body_force", "constraint", "initial_velocity"):
            for k, entry in enumerate(getattr(self, table)):
                if mesh is None:
                    if entry.group is not None:
                        raise _refuse(
                            "physical groups name parts of a mesh body (geometry.mesh); give edge or x, y",
                            table,
                            k,
                            "group",
                        )
                    continue
                if entry.edge is not None:
                    raise _refuse(
                        "a mesh body has no rows of nodes at an edge; name a physical group of the mesh "
                        '(group = "NAME") or a rectangle x, y',
                        table,
                        k,
                        "edge",
                    )
                if table == "traction" and entry.group is None:
                    raise _refuse(
                        'on a mesh body a traction acts on a physical group of boundary sides; give group = "NAME"',
                        table,
                        k,
                    )
                if entry.group is not None and entry.group not in mesh.names:
                    raise _refuse(
                        f"no physical group {entry.group!r} in the mesh; it has "
                        + (
                            ", ".join(repr(n) for n in mesh.names) or "none (name them in gmsh: Physical ...)"
                        ),
                        table,
                        k,
                        "group",
                    )
                if table == "traction":
                    try:
                        meshes.boundary_measure(mesh, entry.group)
                    except meshes.MeshError as e:
                        raise _refuse(str(e), table, k, "group") from None
        for k, entry in enumerate(self.more_materials, start=1):
            if entry.group is None:
                continue
            if mesh is None:
                raise _refuse(
                    "physical groups name parts of a mesh body (geometry.mesh); give a box x, y",
                    "material",
                    k,
                    "group",
                )
            if entry.group not in mesh.names:
                shown = ", ".join(repr(n) for n in mesh.names) or "none (name them in gmsh: Physical ...)"
                raise _refuse(
                    f"no physical group {entry.group!r} in the mesh; it has {shown}", "material", k, "group"
                )
        return self

    @model_validator(mode="after")
    def _mesh_in_metres(self):
        """A mesh drawn in other units than m (or scaled wrong) has cells far from the horizon's
        size: refused where the horizon spans outside 1 to MAX_HORIZON_CELLS mean cell sizes."""
        mesh, delta = self.geometry.mesh_body, self.discretization.horizon
        if mesh is None or delta is None or self.model.kind == "fpm":
            return self
        ratio = delta / mesh.size
        if not 1.0 < ratio <= MAX_HORIZON_CELLS:
            raise _refuse(
                f"the mesh's mean cell size is {mesh.size:.4g} m (at scale {self.geometry.scale:g}), "
                f"{ratio:.3g} of them in the horizon {delta:.4g} m, outside (1, {MAX_HORIZON_CELLS}]; "
                "check geometry.scale (1e-3 for a mesh drawn in mm) or discretization.horizon",
                "geometry",
                "scale",
            )
        return self

    @model_validator(mode="after")
    def _fpm_needs_a_grid(self):
        """FPM clouds and boundary normals come from a grid clipped to a shape (any 2D shape,
        a 3D box) or a 2D mesh (its boundary nodes on the boundary sides)."""
        if self.model.kind != "pd" and self.geometry.z is not None and not self.geometry.is_box:
            raise _refuse(
                f"'{self.model.kind}' needs a box in 3D so far (the FPM faces of an extruded shape's "
                "sides are a later step); use kind = 'pd', or a box x, y, z without add or cut",
                "model",
                "kind",
            )
        if (
            self.model.kind != "pd"
            and self.geometry.mesh_body is not None
            and self.geometry.mesh_body.dim == 3
        ):
            raise _refuse(
                f"'{self.model.kind}' takes 2D meshes so far (FPM boundary nodes on a 3D mesh's faces "
                "are a later step); use kind = 'pd' with a 3D geometry.mesh, or a box x, y, z",
                "model",
                "kind",
            )
        return self

    @model_validator(mode="after")
    def _notches_inside_the_plate(self):
        g = self.geometry
        (x0, x1), (y0, y1) = g.bounds
        zs = g.z_range
        for k, notch in enumerate(self.notch):
            if notch.polygon is not None:
                if g.dimension == 2:
                    raise _refuse(
                        "a planar polygon notch needs a 3D body (geometry.z); in 2D give "
                        "points = [[x, y], ...] or start and end",
                        "notch",
                        k,
                        "polygon",
                    )
                if not notch.plane.area_within((x0, y0, zs[0]), (x1, y1, zs[1])) > 0.0:
                    raise _refuse(
                        f"lies outside the body's box x in {[x0, x1]}, y in {[y0, y1]}, z in {zs}; "
                        "move it at least partly inside",
                        "notch",
                        k,
                        "polygon",
                    )
                continue
            key = ("points",) if notch.points is not None else ()
            if g.dimension == 2 and g.outline is not None:
                outside = shapes.outside(g.outline, notch.vertices)
                if outside is not None:
                    raise _refuse(
                        f"reaches outside the body at {outside}; keep the notch within the body",
                        "notch",
                        k,
                        *key,
                    )
                continue
            # A rectangle holds the whole polyline when it holds its points.
            for j, (x, y) in enumerate(notch.vertices):
                if not (x0 <= x <= x1 and y0 <= y <= y1):
                    raise _refuse(
                        f"point {[x, y]} lies outside the plate x in {[x0, x1]}, y in {[y0, y1]}; move it inside",
                        "notch",
                        k,
                        *(key or [("start", "end")[j]]),
                    )
            if notch.z is not None and zs is not None and not (zs[0] <= notch.z[0] and notch.z[1] <= zs[1]):
                raise _refuse(
                    f"{notch.z} reaches outside the body z in {zs}; keep it within", "notch", k, "z"
                )
            if notch.z is not None and notch.z[0] == notch.z[1]:
                raise _refuse(f"{notch.z} has no height; give [z0, z1] with z1 > z0", "notch", k, "z")
        return self

    @model_validator(mode="after")
    def _crack_angles_need_a_notch_and_pd(self):
        if self.output.crack_angle_window is None:
            return self
        if not self.notch:
            raise _refuse(
                "measures the crack grown from a notch tip; add a [[notch]] or leave the key out",
                "output",
                "crack_angle_window",
            )
        if self.model.kind == "fpm":
            raise _refuse(
                "needs PD nodes to crack (model.kind 'pd' or 'coupled'); leave the key out",
                "output",
                "crack_angle_window",
            )
        return self

    @model_validator(mode="after")
    def _static_takes_displacements(self):
        if self.run.kind == "static":
            for k, c in enumerate(self.constraint):
                if c.velocity is not None:
                    raise _refuse("a static solve takes displacements only", "constraint", k, "velocity")
        return self


# --- the schema read back: keys, kinds, defaults -------------------------------------------------
REQUIRED = object()  # the default of a key that has none


class KeySpec(NamedTuple):
    """One key as the overrides, the messages and the tests read it."""

    kind: Any  # "float", "int", "bool", "str", a ListShape kind ("vec2", ...) or a tuple of choices
    default: Any  # REQUIRED where the key has none
    help: str
    unit: str
    bounds: str  # "> 0", ">= 6", "(0, 1]", or ""
    written: str  # the type as the reference writes it: "number", "[x, y]", ...


def _value_type(info: FieldInfo) -> tuple[Any, list]:
    """A field's type without `| None`, its names (`_named`) and Annotated, and the metadata on
    it, innermost first (as Python flattens Annotated types nested in one another)."""
    annotation, metadata = info.annotation, list(info.metadata)
    if get_origin(annotation) in (Union, types.UnionType):
        annotation = next(a for a in get_args(annotation) if a is not type(None))
    while isinstance(annotation, TypeAliasType) or get_origin(annotation) is Annotated:
        if isinstance(annotation, TypeAliasType):
            annotation = annotation.__value__
        else:
            annotation, *inner = get_args(annotation)
            metadata = inner + metadata
    return annotation, metadata


def _table_of(info: FieldInfo) -> type[_Table] | None:
    """The model of a section field, or of an [[array]] field's entries; None for a value."""
    annotation, _ = _value_type(info)
    if get_origin(annotation) is list:
        annotation = get_args(annotation)[0]
    return annotation if isinstance(annotation, type) and issubclass(annotation, _Table) else None


_TYPE_NAMES = {"float": "number", "int": "integer", "bool": "true or false", "str": "string"}


def _kind(info: FieldInfo) -> tuple[Any, str]:
    """What a field holds: its kind (see KeySpec) and the reference's name for it."""
    annotation, metadata = _value_type(info)
    shapes = [m for m in metadata if isinstance(m, ListShape)]
    if shapes:
        return shapes[-1].kind, shapes[-1].shown
    if get_origin(annotation) is Literal:
        return get_args(annotation), "string"
    return annotation.__name__, _TYPE_NAMES[annotation.__name__]


_LIMITS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _bounds(info: FieldInfo) -> str:
    """A field's numeric constraints as the reference writes them: "> 0", ">= 6", "(0, 1]"."""
    limits = {
        name: getattr(m, name)
        for m in _value_type(info)[1]
        for name in _LIMITS
        if isinstance(m, getattr(annotated_types, name.title()))
    }
    low = next((n for n in ("gt", "ge") if n in limits), None)
    high = next((n for n in ("lt", "le") if n in limits), None)
    if low and high:
        return f"{'(' if low == 'gt' else '['}{limits[low]:g}, {limits[high]:g}{')' if high == 'lt' else ']'}"
    return " ".join(f"{_LIMITS[n]} {limits[n]:g}" for n in (low, high) if n)


def _must(bounds: str) -> str:
    """Bounds as a message says them: "be positive", "be >= 6", "lie in (0, 1]"."""
    if bounds == "> 0":
        return "be positive"
    return f"lie in {bounds}" if bounds[0] in "([" else f"be {bounds}"


def _spec(info: FieldInfo) -> KeySpec:
    extra = info.json_schema_extra or {}
    default = REQUIRED if info.default is PydanticUndefined else info.default
    kind, written = _kind(info)
    return KeySpec(kind, default, info.description or "", extra.get("unit", ""), _bounds(info), written)


def _keys(table: type[_Table]) -> dict[str, KeySpec]:
    return {name: _spec(info) for name, info in table.model_fields.items()}


SECTIONS = {
    n: _keys(_table_of(f)) for n, f in Case.model_fields.items() if get_origin(f.annotation) is not list
}
ARRAYS = {n: _keys(_table_of(f)) for n, f in Case.model_fields.items() if get_origin(f.annotation) is list}


# --- pydantic's errors as one line naming the key -----------------------------------------------
def _shown(key: str) -> str:
    """A key as the message shows it: quoted when empty or when it holds a line break or other
    control."""
    return key if key and key.isprintable() else repr(key)


def _dotted(loc) -> str:
    """("notch", 0, "start") -> "notch[0].start"; the further materials as the case file writes
    them, ("more_materials", 0, "x") -> "material[1].x"."""
    if len(loc) > 1 and loc[0] == "more_materials" and isinstance(loc[1], int):
        loc = ("material", loc[1] + 1, *loc[2:])
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else ("." if text else "") + _shown(str(part))
    return text


def _field_at(loc) -> tuple[FieldInfo | None, type[_Table] | None]:
    """The field a location leads to (None at the top) and the table holding its keys."""
    info, table = None, Case
    for part in loc:
        if isinstance(part, int):
            continue
        if table is None or part not in table.model_fields:
            return None, None
        info = table.model_fields[part]
        table = _table_of(info)
    return info, table


_EXPECTED = {
    "float_type": "a finite number",
    "finite_number": "a finite number",
    "int_type": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "string_type": "a string",
}


def _message(error) -> str:
    """One validation error as `key: what is wrong; the fix`."""
    loc, error_type, given = tuple(error["loc"]), error["type"], error.get("input")
    info, table = _field_at(loc)
    if error_type in (RULE, SHAPE):
        return f"{_dotted(loc + tuple(error['ctx']['key']))}: {error['ctx']['message']}"
    if error_type == "extra_forbidden":
        holder = _field_at(loc[:-1])[1]
        what = "section" if len(loc) == 1 else "key"
        # (The further materials are [[material]] entries in a case file.)
        allowed = sorted(k for k in holder.model_fields if k != "more_materials")
        return f"{_dotted(loc)}: unknown {what}; allowed {what}s are {', '.join(allowed)}"
    if not loc:
        return "case: expected a TOML table at the top level"
    name = _dotted(loc)
    if error_type == "missing":
        if table is not None:
            return f"{name}: missing section [{name}]"
        spec = _spec(info)
        return f"{name}: missing ({spec.help}" + (f", in {spec.unit})" if spec.unit else ")")
    if error_type in ("model_type", "dict_type"):
        return f"{name}: expected a table, got {given!r}"
    if error_type == "list_type" and len(loc) == 1 and loc[0] in ARRAYS:
        return f"{name}: expected one or more [[{name}]] tables"
    if error_type in _EXPECTED:
        return f"{name}: expected {_EXPECTED[error_type]}, got {given!r}"
    if error_type == "literal_error":
        choices = ", ".join(repr(c) for c in _spec(info).kind)
        return f"{name}: {given!r} is not one of {choices}"
    if error_type in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        spec = _spec(info)
        why = (info.json_schema_extra or {}).get("why") or (f"({spec.unit})" if spec.unit else "")
        return f"{name}: must {_must(spec.bounds)}" + (f" {why}" if why else "") + f", got {given!r}"
    return f"{name}: {error['msg']}"


_FORM_ERRORS = {"missing", "model_type", "dict_type", "list_type", "literal_error", SHAPE, *_EXPECTED}


def _first_error(e: ValidationError) -> str:
    """The error to report of several: an unknown key first (most likely a misspelt one, whose
    "missing" twin follows from it), then a value of the wrong form, then a value out of range;
    in the order of the schema within each."""

    def rank(error) -> int:
        return 0 if error["type"] == "extra_forbidden" else 1 if error["type"] in _FORM_ERRORS else 2

    return _message(min(e.errors(include_url=False), key=rank))


def validate(raw: dict, source: Path | None = None) -> Case:
    """The case of a TOML table (as tomllib reads it); `CaseError` names the first bad key."""
    try:
        return Case.model_validate(raw, context={"source": source})
    except ValidationError as e:
        raise CaseError(_first_error(e)) from None


# --- the reference ------------------------------------------------------------------------------
REFERENCE_COMMAND = "peripoint case-reference > docs/case-reference.md"


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    return repr(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _reference_rows(table: type[_Table]) -> list[str]:
    rows = ["| key | type | default | unit | allowed | description |", "|---|---|---|---|---|---|"]
    for name, spec in _keys(table).items():
        if isinstance(spec.kind, tuple):
            allowed = ", ".join(f"`{_toml(c)}`" for c in spec.kind)
        else:
            allowed = spec.bounds or "-"
        if spec.default is REQUIRED:
            default = "required"
        else:
            default = "-" if spec.default is None else f"`{_toml(spec.default)}`"
        cells = [f"`{name}`", spec.written, default, spec.unit or "-", allowed, spec.help]
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return rows


def reference_header(section: str) -> str:
    """How the reference heads a section of the case: [name], [[name]] for arrays of tables; the
    further materials as the [[material]] entries after the first, as case files write them."""
    if section == "more_materials":
        return "[[material]], the entries after the first"
    return f"[[{section}]]" if section in ARRAYS else f"[{section}]"


def case_reference() -> str:
    """docs/case-reference.md: every section and key of the schema, as Markdown."""
    lines = [
        f"<!-- Generated from the schema in python/peripoint/case.py by `{REFERENCE_COMMAND}`;",
        "     edit the schema and run that command, not this file. -->",
        "",
        "# Case-file reference",
        "",
        "A case file is TOML (UTF-8 text). Units are SI (m, s, Pa, kg/m^3, J/m^2); '-' in the unit",
        "column marks a pure number. Sections marked [[name]] are arrays of tables: give one table",
        "per entry. Any key may be overridden on the command line with `--set section.key=value`",
        "(`--set array.N.key=value` for entry N of an array).",
    ]
    for name, info in Case.model_fields.items():
        table = _table_of(info)
        header = reference_header(name)
        need = " Required." if info.is_required() else ""
        intro = f"{info.description[0].upper()}{info.description[1:]}.{need}"
        lines += ["", f"## {header}", "", intro, ""]
        lines += [" ".join(table.__doc__.split()), ""]
        lines += _reference_rows(table)
        lines += _nested_reference(name, table)
    return "\n".join(lines) + "\n"


def _nested_reference(name: str, table: type[_Table]) -> list[str]:
    """The arrays of tables inside a section ([[geometry.add]], [[geometry.cut]]): one block per
    kind of entry, after the section."""
    nested: dict[type[_Table], list[str]] = {}
    for key, info in table.model_fields.items():
        entry = _table_of(info)
        if entry is not None:
            nested.setdefault(entry, []).append(key)
    lines = []
    for entry, keys in nested.items():
        headers = " and ".join(f"[[{name}.{k}]]" for k in keys)
        lines += ["", f"### {headers}", "", " ".join(entry.__doc__.split()), ""]
        lines += _reference_rows(entry)
    return lines


# --- reading a case file ------------------------------------------------------------------------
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
        elif i == 1 and parts[0] in ARRAYS and p.isdigit():
            # A single [notch] table where [[notch]] entries may stand: it is entry 0.
            if int(p) != 0:
                raise CaseError(f"{shown}: no entry {_shown(p)} in [{above}] (a single table is entry 0)")
            if last:
                example = next(iter(ARRAYS[parts[0]]))
                raise CaseError(
                    f"{shown}: [{above}] is a table; set one of its keys, e.g. {above}.0.{example}"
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
