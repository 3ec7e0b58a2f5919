#!/usr/bin/env python3
"""FPM verification tables (static solves, python/peripoint/verification.py):

    python benches/bench_fpm_convergence.py            # full tables (about a minute)
    python benches/bench_fpm_convergence.py --quick    # the sizes the tests use

1. Timoshenko cantilever (48 x 12, plane stress): relative L2 displacement error and the
   observed order between refinements.
2. Centre crack in a plate under remote tension: K_I from the crack-opening profile and from
   near-tip displacement extrapolation, against K = sigma sqrt(pi a) sqrt(sec(pi a / W)).
3. The Lamé ring under internal pressure (FPM nodes on a concave and a convex circle), on the
   clipped grid and on a triangle mesh: the relative L2 displacement error, its order, the hoop
   stress error at the bore, and the L2 error with the boundary nodes in each other's clouds.
4. examples/plate_with_hole_static.toml (d/W = 0.1): the peak hoop stress at the hole over the
   remote stress against Howland's 3.03, at 5, 10 and 20 spacings per hole radius (the last is
   the example; --quick runs 5 only), and the same from the clipped grid's staircase of nodes.

Writes the tables to benches/results/bench_fpm_convergence.json (`_results`: at full size, or
with --results DIR).
"""

from __future__ import annotations

import argparse
import math
import os
import time
import warnings
from pathlib import Path

import _results

from peripoint import verification

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "plate_with_hole_static.toml"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    _results.add_arguments(p)
    a = p.parse_args()
    warnings.simplefilter("ignore")
    cant = (8, 16, 32) if a.quick else (4, 8, 16, 32, 64)
    crack = (2, 4, 8) if a.quick else (2, 4, 8, 16, 24)
    ring = (10, 20) if a.quick else (5, 10, 20, 40)
    hole = (5,) if a.quick else (5, 10, 20)
    out = {"cantilever": [], "centre_crack": [], "lame_ring": [], "plate_with_hole": []}
    print("Timoshenko cantilever, 13-node clouds")
    print(f"{'cells in depth':>15} {'nodes':>7} {'L2 error':>10} {'order':>6} {'seconds':>8}")
    prev = None
    for k in cant:
        t = time.perf_counter()
        r = verification.timoshenko_cantilever(k)
        r["seconds"] = time.perf_counter() - t
        order = math.log2(prev / r["error_l2"]) if prev else float("nan")
        prev = r["error_l2"]
        r["order"] = order
        out["cantilever"].append(r)
        print(f"{k:>15} {r['nodes']:>7} {r['error_l2']:>10.3e} {order:>6.2f} {r['seconds']:>8.2f}")
    print("\nCentre crack, a/W = 0.1, H/W = 2, 13-node clouds")
    print(
        f"{'spacings per a':>15} {'nodes':>7} {'K (COD profile)':>16} {'K (near tip)':>13} "
        f"{'face residual':>14} {'seconds':>8}"
    )
    for c in crack:
        t = time.perf_counter()
        r = verification.centre_crack_plate(c)
        r["seconds"] = time.perf_counter() - t
        out["centre_crack"].append(r)
        print(
            f"{c + 0.5:>15} {r['nodes']:>7} {r['K_error']:>+15.1%} {r['K_near_tip_error']:>+13.1%} "
            f"{r['face_traction_residual']:>14.1e} {r['seconds']:>8.2f}"
        )
    print("\nLamé ring b = 2a under internal pressure, FPM nodes on both circles")
    print(
        f"{'body':>24} {'spacings per a':>15} {'nodes':>7} {'L2 error':>10} {'order':>6} {'hoop error':>11} "
        f"{'L2, boundary nodes in each other clouds':>40} {'seconds':>8}"
    )
    for body, cloud in (("grid", None), ("triangles", None), ("triangles", 13)):
        prev = None
        for n in ring:
            t = time.perf_counter()
            r = verification.lame_annulus(n, body=body, cloud_size=cloud)
            r["seconds"] = time.perf_counter() - t
            r["body"] = body + (f", {cloud}-node clouds" if cloud else "")
            r["order"] = math.log2(prev / r["error_l2"]) if prev else float("nan")
            r["error_l2_boundary_nodes_in_each_others_clouds"] = verification.lame_annulus(
                n, body=body, apart=False, cloud_size=cloud
            )["error_l2"]
            prev = r["error_l2"]
            out["lame_ring"].append(r)
            print(
                f"{r['body']:>24} {n:>15} {r['nodes']:>7} {r['error_l2']:>10.3e} {r['order']:>6.2f} "
                f"{r['hoop_error']:>11.2%} {r['error_l2_boundary_nodes_in_each_others_clouds']:>40.3e} "
                f"{r['seconds']:>8.2f}"
            )
    print(f"\nPlate with a hole, d/W = 0.1 ({EXAMPLE.name}): peak hoop stress / remote, Howland 3.03")
    print(
        f"{'spacings per r':>15} {'nodes':>8} {'factor':>7} {'error':>7} {'order':>6} {'least':>6} "
        f"{'clipped grid staircase':>23} {'seconds':>8}"
    )
    prev = None
    for n in hole:
        t = time.perf_counter()
        r = verification.plate_with_hole(EXAMPLE, n)
        r["seconds"] = time.perf_counter() - t
        r["order"] = math.log2(prev / abs(r["error"])) if prev else float("nan")
        r["factor_staircase"] = verification.plate_with_hole(EXAMPLE, n, boundary="staircase")["factor"]
        prev = abs(r["error"])
        out["plate_with_hole"].append(r)
        print(
            f"{n:>15} {r['nodes']:>8} {r['factor']:>7.3f} {r['error']:>+7.1%} {r['order']:>6.2f} "
            f"{r['least_hoop_over_remote']:>6.2f} {r['factor_staircase']:>23.3f} {r['seconds']:>8.1f}"
        )
    size = (
        f"cantilever {', '.join(map(str, cant))} cells in depth; "
        f"centre crack {', '.join(str(c + 0.5) for c in crack)} spacings per half-length; "
        f"Lamé ring {', '.join(map(str, ring))} and plate with a hole {', '.join(map(str, hole))} "
        "spacings per radius"
    )
    _results.write(a, _results.header("bench_fpm_convergence", os.cpu_count(), size, not a.quick), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
