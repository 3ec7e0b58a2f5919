"""Several materials on one body ([[material]]): a plane wave crossing a bimaterial interface.

A strip 220 mm long along x, every node held at u_y = 0 (uniaxial strain: a 1D wave of the
uniaxial-strain modulus M, the same multiple of E in both materials as nu is the same), of
material 1 for x < 120 mm and material 2 beyond (E2 = 3 E1, rho2 = 1.5 rho1: Z2 / Z1 =
sqrt(4.5) = 2.121, c2 / c1 = sqrt(2)). A band of b = 20 mm, x in [60, 80] mm, starts at
v_x = v0 sin^2(pi (x - 60 mm) / b): it splits into two halves of v0 / 2, and the right-going one meets the interface.
Stress reflection coefficient R = (Z2 - Z1) / (Z2 + Z1) = 0.3595: the reflected pulse carries
particle velocity -R v0 / 2 and the transmitted one (1 - R) v0 / 2. At t = 4.5 b / c1 both are
clear of the interface and of the other half (which by then came back from the free left end,
2 b behind the reflected one), at known places: the reflected pulse over
[x_I - 2.5 b, x_I - 1.5 b], the transmitted one over [x_I + 1.5 b r, x_I + 2.5 b r], r = c2 / c1.
Their peak velocities (of the column means) give R twice. Tolerance 5 % of R (the issue's): a body that
takes one material's impedance for the other (R = 0), the arithmetic mean of the moduli at FPM
interface rows of Navier form (continuous strain, R of the wrong sign), or the density of one
material for both (R = 0.18 or 0.50) fail it."""

import math

import numpy as np
import pytest

import peripoint
from peripoint.case import CaseError, validate

E1, RHO1 = 72e9, 2440.0
E2, RHO2 = 3 * E1, 1.5 * RHO1
X_I, B, L = 0.12, 0.02, 0.22
R_EXPECTED = (math.sqrt(E2 * RHO2) - math.sqrt(E1 * RHO1)) / (math.sqrt(E2 * RHO2) + math.sqrt(E1 * RHO1))
V0 = 1.0


def _smooth_pulse() -> list[dict]:
    """v_x = V0 sin^2(pi (x - 60 mm) / B) over [60, 80] mm, one entry per column of nodes (dx =
    1 mm, cell-centred): a pulse without the jumps that make a lattice ring."""
    columns = 0.0605 + 1e-3 * np.arange(20)
    return [
        {
            "x": [float(c) - 1e-4, float(c) + 1e-4],
            "value": [V0 * math.sin(math.pi * (c - 0.06) / B) ** 2, 0.0],
        }
        for c in columns
    ]


def _strip(kind: str) -> dict:
    raw = {
        "case": {"name": f"bimaterial_{kind}"},
        "model": {"kind": kind},
        "geometry": {"x": [0.0, L], "y": [0.0, 0.01], "thickness": 1e-3},
        "discretization": {"spacing": 1e-3, "horizon": 3e-3},
        "material": [
            {"E": E1, "density": RHO1, "G0": 200.0},
            {"name": "stiff", "E": E2, "density": RHO2, "G0": 200.0, "x": [X_I, L]},
        ],
        "constraint": [{"x": [0.0, L], "component": "y", "displacement": 0.0}],
        "initial_velocity": _smooth_pulse(),
        "run": {"breaking": False},
        "time": {"end": 1e-6},
    }
    if kind == "fpm":
        del raw["discretization"]["horizon"]
        raw["material"] = [{k: v for k, v in m.items() if k != "G0"} for m in raw["material"]]
    if kind == "coupled":
        # Material 1 in PD, material 2 in FPM: the interface is the PD-FPM interface.
        raw["pd_zone"] = [{"x": [0.0, X_I]}]
    return raw


@pytest.mark.xfail(
    strict=True,
    reason="not met yet: with a stiffness contrast the interface reflects too little (R about 0.25 "
    "to 0.32 of 0.36 from the reflected pulse). FPM: a member's stress near the interface comes "
    "from a fit across the kink of u (it needs a fit over its own material only); PD: the "
    "interface bonds (halves of equal length) form a layer of the wrong compliance a horizon "
    "thick, not thin against this pulse (20 mm against delta = 3 mm)",
)
@pytest.mark.parametrize("kind", ["pd", "fpm", "coupled"])
def test_a_wave_reflects_and_transmits_with_the_impedance_ratio(kind):
    engine, grid, derived = peripoint.build_engine(validate(_strip(kind)))
    assert derived["material_nodes"] == {"material 0": 1200, "stiff": 1000}
    # The uniaxial-strain wave speed of material 1: bond-based PD and plane stress with
    # nu = 1/3 have M = E / (1 - nu^2) = 9E/8.
    c1 = math.sqrt(9 / 8 * E1 / RHO1)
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
    from_reflection, from_transmission = 2 * reflected / V0, 1 - 2 * transmitted / V0
    print(
        f"{kind}: R from the reflected pulse {from_reflection:.4f}, from the transmitted "
        f"{from_transmission:.4f}, impedances {R_EXPECTED:.4f}"
    )
    assert abs(from_reflection / R_EXPECTED - 1) < 0.05
    assert abs(from_transmission / R_EXPECTED - 1) < 0.05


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
    ],
)
def test_bad_materials_are_one_line_naming_the_key(change, names):
    raw = _strip("pd")
    change(raw["material"])
    with pytest.raises(CaseError) as e:
        validate(raw)
    assert names in str(e.value) and "\n" not in str(e.value)
