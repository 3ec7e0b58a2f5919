"""Several materials on one body ([[material]]): a plane wave crossing a bimaterial interface,
and a bimaterial bar in tension.

The wave: a free strip 660 mm long along x and 10 mm wide (a bar: its long waves run at
c = sqrt(E / rho) in plane stress, and PD with nu = 1/3 matches that E), of material 1 for
x < X_I = 360 mm and material 2 beyond (E2 = 3 E1, rho2 = 1.5 rho1: Z2 / Z1 = sqrt(4.5) =
2.121, c2 / c1 = sqrt(2)). A band of B = 60 mm, x in [180, 240] mm, starts at
v_x = v0 sin^2(pi (x - 180 mm) / B): it splits into two halves of v0 / 2, and the right-going
one meets the interface. Stress reflection coefficient R = (Z2 - Z1) / (Z2 + Z1) = 0.3592: the
reflected pulse carries particle velocity -R v0 / 2 and the transmitted one (1 - R) v0 / 2. At
t = 4.5 B / c1 both are clear of the interface and of the other half (which by then came back
from the free left end, 2 B behind the reflected one), at known places: the reflected pulse
about X_I - 2 B, the transmitted one about X_I + 2 r B, r = c2 / c1. Their peak velocities (of
the column means) give R twice. Tolerance 5 % of R (the issue's). The pulse is 20 horizons
long: the interface acts over a layer a horizon or a cloud thick (the PD interface bonds, the
one-sided FPM clouds), which a pulse of 7 horizons (B = 20 mm) still feels (R 11 % low in PD).
Wrong rules fail it: one material's impedance for both (R = 0), FPM clouds across the interface
(Navier rows with each node's own stiffness: R = 0.25), one density for both (R = 0.18)."""

import math

import numpy as np
import pytest

import peripoint
from peripoint.case import CaseError, validate
from peripoint.runner import solve_static

E1, RHO1 = 72e9, 2440.0
E2, RHO2 = 3 * E1, 1.5 * RHO1
B = 0.06
X_I, L = 6 * B, 11 * B
R_EXPECTED = (math.sqrt(E2 * RHO2) - math.sqrt(E1 * RHO1)) / (math.sqrt(E2 * RHO2) + math.sqrt(E1 * RHO1))
V0 = 1.0


def _smooth_pulse() -> list[dict]:
    """v_x = V0 sin^2(pi (x - 3 B) / B) over [3 B, 4 B], one entry per column of nodes (dx =
    1 mm, cell-centred): a pulse without the jumps that make a lattice ring."""
    columns = 3 * B + 0.5e-3 + 1e-3 * np.arange(round(B / 1e-3))
    return [
        {
            "x": [float(c) - 1e-4, float(c) + 1e-4],
            "value": [V0 * math.sin(math.pi * (c - 3 * B) / B) ** 2, 0.0],
        }
        for c in columns
    ]


def _strip(kind: str, pd_zone_end: float = X_I + B) -> dict:
    raw = {
        "case": {"name": f"bimaterial_{kind}"},
        "model": {"kind": kind},
        "geometry": {"x": [0.0, L], "y": [0.0, 0.01], "thickness": 1e-3},
        "discretization": {"spacing": 1e-3, "horizon": 3e-3},
        "material": [
            {"E": E1, "density": RHO1, "G0": 200.0},
            {"name": "stiff", "E": E2, "density": RHO2, "G0": 200.0, "x": [X_I, L]},
        ],
        "initial_velocity": _smooth_pulse(),
        "run": {"breaking": False},
        "time": {"end": 1e-6},
    }
    if kind == "fpm":
        del raw["discretization"]["horizon"]
        raw["material"] = [{k: v for k, v in m.items() if k != "G0"} for m in raw["material"]]
    if kind == "coupled":
        # PD up to pd_zone_end, FPM beyond.
        raw["pd_zone"] = [{"x": [0.0, pd_zone_end]}]
    return raw


def _reflection(raw: dict, modulus: float = 1.0) -> tuple[float, float]:
    """R from the reflected and from the transmitted pulse (module doc); the waves run at
    sqrt(modulus E / rho)."""
    engine, grid, derived = peripoint.build_engine(validate(raw))
    assert derived["material_nodes"] == {"material 0": 3600, "stiff": 3000}
    c1 = math.sqrt(modulus * E1 / RHO1)
    r = math.sqrt((E2 / RHO2) / (E1 / RHO1))
    t_end = 4.5 * B / c1
    engine.run(round(t_end / engine.dt))
    x, v = grid.positions[:, 0], engine.velocity()[:, 0]
    columns = np.unique(x)
    profile = np.array([v[x == c].mean() for c in columns])

    def peak(centre: float, half_width: float, sign: float) -> float:
        """The largest of sign * v_x (the column means) within half_width of centre."""
        return float((sign * profile[np.abs(columns - centre) < half_width]).max())

    t = engine.time
    reflected = peak(X_I + 2.5 * B - c1 * t, 0.75 * B, -1.0)
    transmitted = peak(X_I + r * (c1 * t - 2.5 * B), 0.75 * r * B, 1.0)
    return 2 * reflected / V0, 1 - 2 * transmitted / V0


@pytest.mark.parametrize("kind", ["pd", "fpm", "coupled"])
def test_a_wave_reflects_and_transmits_with_the_impedance_ratio(kind):
    """Coupled: the material interface in the PD zone, 60 mm before the PD-FPM interface, which
    the transmitted pulse then crosses in material 2."""
    from_reflection, from_transmission = _reflection(_strip(kind))
    print(
        f"{kind}: R from the reflected pulse {from_reflection:.4f}, from the transmitted "
        f"{from_transmission:.4f}, impedances {R_EXPECTED:.4f}"
    )
    assert abs(from_reflection / R_EXPECTED - 1) < 0.05
    assert abs(from_transmission / R_EXPECTED - 1) < 0.05


def test_a_pd_zone_that_ends_at_a_material_interface_is_refused():
    """There the wave reflects as from a stiffer interface (R 0.475 against 0.359: the PD bonds
    across the interface and the FPM layer's traction condition both act on it), so the engine
    builder refuses it with one line naming pd_zone."""
    with pytest.raises(CaseError) as e:
        peripoint.build_engine(validate(_strip("coupled", pd_zone_end=X_I - 0.4e-3)))
    assert str(e.value).startswith("pd_zone: ") and "material interface" in str(e.value)
    assert "\n" not in str(e.value)


def test_one_material_in_two_entries_is_the_body_of_one_bit_for_bit():
    """A second [[material]] with the first one's constants changes nothing: the same bond
    weights, rows, masses and steps."""
    one = _strip("coupled")
    two = _strip("coupled")
    one["material"] = one["material"][:1]
    two["material"][1].update(E=E1, density=RHO1)
    fields = []
    for raw in (one, two):
        engine, _, _ = peripoint.build_engine(validate(raw))
        engine.run(40)
        fields.append(np.concatenate([engine.displacement().ravel(), engine.velocity().ravel()]))
    assert np.array_equal(fields[0], fields[1])


@pytest.mark.parametrize(
    ("change", "names"),
    [
        (lambda m: m[0].update(x=[0.0, 0.1]), "material[0].x"),
        (lambda m: m[1].pop("x"), "material[1].x"),
        (lambda m: m[1].update(model="bilinear"), "material[1].model"),
        (lambda m: m[1].update(nu=0.25), "material[1].nu"),
        (lambda m: m[1].update(plane="strain"), "plane"),
        (lambda m: (m[1].pop("x"), m[1].update(group="insert")), "material[1].group"),
    ],
)
def test_bad_materials_are_one_line_naming_the_key(change, names):
    raw = _strip("pd")
    change(raw["material"])
    with pytest.raises(CaseError) as e:
        validate(raw)
    assert names in str(e.value) and "\n" not in str(e.value)


def test_a_bimaterial_bar_in_tension_has_the_uniform_stress_to_round_off():
    """FPM statics, 2D and 3D: a bar of two materials (E2 = 3 E1, nu = 0 so that nothing
    contracts and the exact solution is uniaxial) clamped at the left end, pulled by
    sigma = 10 MPa at the right. The exact solution is piecewise linear, u_x = sigma x / E1 in
    material 1 and its continuation with slope sigma / E2 in material 2, with a uniform stress.
    The one-sided clouds fit it exactly and the interface layer's condition sigma_1 n =
    sigma_2 n holds it, so every node's stress is sigma to round-off (1e-9). Clouds across the
    interface would give each material a mixed strain near it (errors of tens of percent there),
    and rows that made the strain continuous would give sigma E2 / E1 or E1 / E2 somewhere."""
    for z in (None, [0.0, 0.004]):
        raw = {
            "case": {"name": "bimaterial_bar"},
            "model": {"kind": "fpm"},
            "geometry": {"x": [0.0, 0.04], "y": [0.0, 0.01]},
            "discretization": {"spacing": 1e-3},
            "material": [
                {"E": E1, "nu": 0.0, "density": RHO1},
                {"E": E2, "nu": 0.0, "density": RHO2, "x": [0.02, 0.04]},
            ],
            "constraint": [{"edge": "left", "displacement": 0.0}],
            "traction": [{"edge": "right", "value": [10e6, 0.0]}],
            "run": {"kind": "static"},
        }
        if z is None:
            raw["geometry"]["thickness"] = 1e-3
        else:
            raw["geometry"]["z"] = z
            raw["traction"][0]["value"] = [10e6, 0.0, 0.0]
        engine, grid, _ = peripoint.build_engine(validate(raw))
        u, _ = solve_static(engine, grid.dim)
        engine.set_displacement(u)
        stress = engine.stresses()
        xx = stress[:, 0] / 10e6 - 1
        others = np.abs(stress[:, 1:]).max() / 10e6
        print(
            f"{grid.dim}D: max |sigma_xx / sigma - 1| = {np.abs(xx).max():.1e}, other components {others:.1e}"
        )
        assert np.abs(xx).max() < 1e-9 and others < 1e-9


def test_the_frames_show_each_nodes_material(tmp_path):
    """ParaView colours by the 'material' point field: each node's [[material]] entry."""
    import meshio

    raw = _strip("pd")
    raw["time"] = {"steps": 2}
    raw["output"] = {"frames": 1, "damage_png": False}
    peripoint.run(validate(raw), tmp_path / "out")
    frame = sorted((tmp_path / "out").glob("*.vtu"))[-1]
    material = meshio.read(frame).point_data["material"]
    assert np.bincount(material).tolist() == [3600, 3000]


def test_switching_keeps_pd_zones_off_material_interfaces():
    """Adaptive switching keeps the rule the builder checks: once the PD zone reaches a material
    interface, no PD node bonds to an FPM node of another material. The pulse of the reflection
    test against a material 2 a hundred times stiffer (R = 0.82), a threshold (chi = 0.01 of the
    smallest critical stretch, 3.6e-6, a strain scan every 5 steps) that the pulse's strain
    passes in material 1 (9e-5) and not in material 2 (2e-6, transmitted), the PD zone starting
    130 mm behind the pulse. The front check of the bonds across the interface (their stretch is
    mostly material 1's) takes most of material 2's nodes next to it along; the rule
    (`Switching::take_partners_across_interfaces`) makes sure of the rest."""
    from scipy.spatial import cKDTree

    from peripoint.model import material_of_nodes

    raw = _strip("coupled", pd_zone_end=0.05)
    raw["material"][1]["E"] = 100 * E1
    raw["switching"] = {"enabled": True, "chi": 0.01, "scan_every": 5}
    case = validate(raw)
    engine, grid, _ = peripoint.build_engine(case)
    engine.run(round(4.5 * B / math.sqrt(E1 / RHO1) / engine.dt))
    pd = engine.node_kind() == 0
    material = material_of_nodes(case, grid)
    assert (pd & (material == 0) & (grid.positions[:, 0] > X_I - 0.01)).sum() == 100, (
        "PD reached the interface"
    )
    assert (pd & (material == 1)).sum() > 0, "the rule took PD across"
    reach = 3.5e-3  # delta + dx / 2
    fpm = np.nonzero(~pd)[0]
    near = cKDTree(grid.positions[fpm]).query_ball_point(grid.positions[pd], reach)
    mixed = sum(
        int((material[fpm[partners]] != m).any()) for m, partners in zip(material[pd], near) if partners
    )
    assert mixed == 0


def test_the_interface_holds_in_uniaxial_strain():
    """FPM, every node held at u_y = 0 (uniaxial strain: waves at sqrt(M / rho), M = E / (1 -
    nu^2) in plane stress, the same multiple of E in both materials): the interface layer's
    nodes, held in y, follow the continuity of the traction in x, and R is the impedances'
    within 5 %."""
    raw = _strip("fpm")
    raw["constraint"] = [{"x": [0.0, L], "component": "y", "displacement": 0.0}]
    from_reflection, from_transmission = _reflection(raw, modulus=9 / 8)
    print(f"R {from_reflection:.4f}, {from_transmission:.4f}; impedances {R_EXPECTED:.4f}")
    assert abs(from_reflection / R_EXPECTED - 1) < 0.05
    assert abs(from_transmission / R_EXPECTED - 1) < 0.05


def test_a_material_on_a_mesh_group_takes_its_cells():
    """On a mesh body a [[material]] names a physical group: its cells' nodes are of it."""
    from pathlib import Path

    mesh = Path(__file__).parent / "data" / "bar_quad.msh"
    raw = {
        "model": {"kind": "pd"},
        "geometry": {"mesh": str(mesh), "thickness": 1e-3},
        "discretization": {"horizon": 1.5e-3},
        "material": [
            {"E": E1, "density": RHO1, "G0": 200.0},
            {"name": "bar", "E": E2, "density": RHO2, "G0": 200.0, "group": "bar"},
        ],
        "time": {"steps": 1},
    }
    _, grid, derived = peripoint.build_engine(validate(raw))
    assert derived["material_nodes"] == {"material 0": 0, "bar": grid.nodes}


def test_fic_boundary_rows_with_material_interfaces_are_refused():
    """The interface layer's condition is collocated; FIC boundary rows have none."""
    raw = _strip("fpm")
    raw["fpm"] = {"boundary": "fic"}
    with pytest.raises(CaseError) as e:
        peripoint.build_engine(validate(raw))
    assert str(e.value).startswith("fpm.boundary: ")
