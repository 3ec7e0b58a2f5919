#!/usr/bin/env python3
"""The README's headline table, rendered from the committed results files:

    python benches/headline.py            # rewrite the table in README.md
    python benches/headline.py --check    # exit 1 if README.md's table differs from the files

The table sits between the marker comments ``<!-- headline:start -->`` and
``<!-- headline:end -->`` of README.md, and every figure in it comes from
``benches/results/*.json`` (written by the benches, see `_results`): the Ha & Bobaru benchmark
as the main job runs it (bench_ha_bobaru), Models I to III against all-PD (bench_switching) and
LAMMPS peri/pmb beside Peripoint (bench_lammps); then the time a user waits for each run, from
the shell prompt to the prompt, and where it goes (bench_whole_process). Each row names the command that produced it,
and the lines under the table say where, when, at which size and on how busy a machine (the
5-minute load average when the bench ended) each file was measured.
Nothing here is typed by hand: rerun a bench, then this script.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benches" / "results"
README = ROOT / "README.md"
START = "<!-- headline:start -->"
END = "<!-- headline:end -->"
SOURCES = ("bench_ha_bobaru", "bench_switching", "bench_lammps", "bench_whole_process")
MODELS = (
    ("all-PD", "all-PD, the reference of Models I–III (no outputs)"),
    ("Model I", "Model I: PD zone fixed at x ≥ 41 mm, FPM elsewhere"),
    ("Model II", "Model II: adaptive switching, χ = 0.6"),
    ("Model III", "Model III: adaptive switching, χ = 0.8"),
)


def load(results: Path) -> dict[str, dict]:
    """The results files there, by bench name (missing ones left out)."""
    docs = {}
    for name in SOURCES:
        path = results / f"{name}.json"
        if path.is_file():
            docs[name] = json.loads(path.read_text())
    return docs


def seconds(v: float | None) -> str:
    return "–" if v is None else f"{v:.3g} s"


def branching(x_m: float | None, t_s: float | None) -> str:
    if x_m is None:
        return "no branching"
    return f"x = {1e3 * x_m:.1f} mm" + ("" if t_s is None else f", t = {1e6 * t_s:.1f} µs")


def percent(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f}"


def command(doc: dict) -> str:
    return f"`{doc['command']}`"


def rows(docs: dict[str, dict]) -> list[list[str]]:
    out = []
    hb = docs.get("bench_ha_bobaru")
    if hb:
        f = hb["figures"]
        out.append(
            [
                "all-PD, as the main job runs it (outputs included)",
                f"{f['nodes']:,}",
                "100 → 100",
                seconds(f["loop_s_median"]),
                seconds(f["process_wall_s_median"]),
                "–",
                branching(f["branching_x_m"], f["branching_time_s"]),
                command(hb),
            ]
        )
    sw = docs.get("bench_switching")
    if sw:
        grid_rows = sw["figures"]
        # The finest grid the file holds: the 64,000-node one when it was run.
        grids = list(dict.fromkeys(r["grid"] for r in grid_rows))
        grid = next((g for g in grids if g.startswith("64,000")), grids[-1] if grids else None)
        by_label = {r["label"]: r for r in grid_rows if r["grid"] == grid}
        for label, text in MODELS:
            r = by_label.get(label)
            if r is None:
                continue
            speed = "the reference" if label == "all-PD" else _against_all_pd(r["speedup"])
            out.append(
                [
                    text,
                    f"{r['nodes']:,}",
                    f"{percent(r['pd_fraction_initial'])} → {percent(r['pd_fraction_final'])}",
                    seconds(r["loop_time_s"]),
                    "–",
                    speed,
                    branching(r["branching_x_m"], r["branching_time_s"]),
                    command(sw),
                ]
            )
    lm = docs.get("bench_lammps")
    if lm:
        f = lm["figures"]
        pp, pm = f["peripoint"], f["peripoint_matched"]
        if "lammps" in f:
            lam = f["lammps"]
            ranks = f.get("lammps_ranks") or f["cores"]
            out.append(
                [
                    f"LAMMPS peri/pmb, {ranks} MPI rank{'s' if ranks > 1 else ''}, the same plate and load",
                    f"{lam['particles']:,}",
                    "100 → 100",
                    "–",
                    seconds(lam["wall_s"]),
                    f"Peripoint {f['ratio']:.1f}x faster ({seconds(pp['wall_s'])} with its outputs; "
                    f"{f['ratio_matched_output']:.1f}x, {seconds(pm['wall_s'])} with the deck's)",
                    branching(None if lam["branching_x_mm"] is None else 1e-3 * lam["branching_x_mm"], None),
                    command(lm),
                ]
            )
        if "lammps_pip" in f:
            lp = f["lammps_pip"]
            out.append(
                [
                    f"LAMMPS {lp['version']} (pip `lammps`), peri/pmb/omp on {f['cores']} OpenMP threads",
                    f"{lp['particles']:,}",
                    "100 → 100",
                    "–",
                    seconds(lp["wall_s"]),
                    f"Peripoint {f['ratio_pip']:.1f}x faster ({seconds(pp['wall_s'])} with its outputs)",
                    branching(None if lp["branching_x_mm"] is None else 1e-3 * lp["branching_x_mm"], None),
                    command(lm),
                ]
            )
        if "lammps" not in f and "lammps_pip" not in f:
            out.append(
                [
                    "LAMMPS peri/pmb",
                    f"{pp['nodes']:,}",
                    "–",
                    "–",
                    "–",
                    "not measured: LAMMPS was not installed where the bench ran",
                    "–",
                    command(lm),
                ]
            )
    return out


def waits(docs: dict[str, dict]) -> list[str]:
    """The whole-process table: wall, setup, loop and output seconds per run."""
    wp = docs.get("bench_whole_process")
    if not wp:
        return []
    lines = [
        "",
        f"The time a user waits, `peripoint run CASE` with its default outputs from the prompt to the "
        f"prompt (interpreter start and imports included), and where it goes ({command(wp)}):",
        "",
        "| run | whole process | setup | loop | output | all-PD's whole process over this one's | branching |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in wp["figures"]["runs"]:
        ratio = r.get("faster_than_all_pd")
        against = "–" if ratio is None else f"{ratio:.2f}"
        lines.append(
            f"| {r['run']} | {seconds(r['wall_s'])} | {seconds(r['setup_s'])} | {seconds(r['loop_s'])} "
            f"| {seconds(r['output_s'])} | {against} | {branching(r['branching_x_m'], r['branching_time_s'])} |"
        )
    return lines


def provenance_line(name: str, doc: dict) -> str:
    commit = (doc["commit"] or "unknown")[:10] + (" (modified)" if doc["dirty"] else "")
    size = doc["size"] + ("" if doc["full_size"] else ", a reduced size")
    load = doc.get("load_average")
    busy = "" if not load else f", load average {load[1]:.1f} on {doc['cpus']} CPUs"
    return (
        f"- `{name}.json`: {size}; {doc['cpu']}, {doc['threads']} threads{busy}, "
        f"commit {commit}, {doc['date'][:10]}."
    )


def _against_all_pd(speedup: float) -> str:
    """A loop's speed against all-PD's, in words that read right either side of 1."""
    if speedup >= 1.0:
        return f"{speedup:.2f}x faster than all-PD"
    return f"{1.0 / speedup:.2f}x slower than all-PD"


def render(results: Path = RESULTS) -> str:
    """The lines between the markers."""
    docs = load(results)
    head = [
        "| run | nodes | PD % at 0 → 46 µs | loop | whole process | compared | branching | command |",
        "|---|---|---|---|---|---|---|---|",
    ]
    table = ["| " + " | ".join(r) + " |" for r in rows(docs)]
    if not table:
        table = ["| no results files yet | | | | | | | `python benches/bench_ha_bobaru.py` |"]
    notes = [*waits(docs), "", "Measured (`benches/results/`):"]
    notes += [provenance_line(n, docs[n]) for n in SOURCES if n in docs]
    notes += [f"- `{n}.json`: not measured yet." for n in SOURCES if n not in docs]
    return "\n".join(head + table + notes)


def replaced(text: str, block: str) -> str:
    """`text` with the lines between the markers replaced by `block`."""
    try:
        a = text.index(START) + len(START)
        b = text.index(END, a)
    except ValueError:
        raise SystemExit(f"README.md: the markers {START} and {END} are missing") from None
    return text[:a] + "\n" + block + "\n" + text[b:]


def current(text: str) -> str:
    """The lines between the markers as they are."""
    a = text.index(START) + len(START)
    return text[a : text.index(END, a)].strip("\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="only compare; exit 1 if the README differs")
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of the results files")
    p.add_argument("--readme", type=Path, default=README)
    a = p.parse_args()
    text = a.readme.read_text(encoding="utf-8")
    new = replaced(text, render(a.results))
    if a.check:
        if new != text:
            print(f"{a.readme}: the headline table differs from {a.results}; run python benches/headline.py")
            return 1
        print(f"{a.readme}: the headline table matches {a.results}")
        return 0
    if new != text:
        a.readme.write_text(new, encoding="utf-8")
        print(f"{a.readme}: headline table rewritten from {a.results}")
    else:
        print(f"{a.readme}: headline table up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
