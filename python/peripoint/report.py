"""`peripoint report OUT_DIR [--compare OTHER_OUT ...]`: the pictures of a finished run, and
the comparison figures and table of several runs, in ``OUT_DIR/report/``.

Writes damage maps at chosen times (node kinds beside them for coupled runs), crack-tip position
and speed against time with the Rayleigh speed, energies, the share of PD nodes (coupled and
adaptive runs), an animation of the damage, and ``report.md`` / ``report.html`` (images inline)
with the figures of summary.json. With ``compare``, the curves of all runs overlaid and a table
like the seed talk's: model, PD % at start and end, loop time, speed-up over the first run,
branching x and t.

From Python::

    from peripoint.report import write_report
    rep = write_report("out/pd4242", compare=["out/model1"])
    rep.files  # every file written
"""

from __future__ import annotations

import base64
import csv
import html
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from . import plot
from .results import Run

# The snapshots of the seed talk: t = 0, 32.2 µs and the last frame (None).
DEFAULT_TIMES = (0.0, 32.2e-6, None)
DASH = "–"  # a value the summary does not have


@dataclass
class Report:
    """What :func:`write_report` wrote: the folder, every file, and the two documents."""

    dir: Path
    files: list[Path] = field(default_factory=list)
    markdown: Path | None = None
    html: Path | None = None
    compare_rows: list[dict] = field(default_factory=list)


# --- Numbers --------------------------------------------------------------------------------


def _num(v, scale: float = 1.0, digits: int = 3) -> str:
    """``v * scale`` with ``digits`` significant digits, or a dash for a missing value."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return DASH
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int) and scale == 1.0:
        return f"{v:,}"
    x = float(v) * scale
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    decimals = max(0, digits - 1 - mag)
    return f"{x:,.{decimals}f}"


def _pct(v) -> str:
    return DASH if v is None else f"{100 * float(v):.1f}"


def _tips(tips) -> str:
    if not tips:
        return DASH
    return ", ".join(f"({x * 1e3:.1f}, {y * 1e3:.1f})" for x, y in tips)


def _max_balance_error(run: Run) -> float | None:
    e = run.energy
    if e is None or "balance_error_J" not in e or "external_work_J" not in e:
        return None
    work = float(np.abs(e["external_work_J"]).max())
    return float(np.abs(e["balance_error_J"]).max()) / work if work > 0 else None


def _peak_speed(tracks) -> float | None:
    vals = [float(np.nanmax(tr.speed)) for tr in tracks if np.isfinite(tr.speed).any()]
    return max(vals) if vals else None


def _model_kind(s: dict) -> str:
    """The model of summary.json, with ', adaptive' for runs with PD/FPM switching."""
    sw = s.get("switching")
    adaptive = isinstance(sw, dict) and sw.get("enabled")
    return f"{s.get('model', DASH)}{', adaptive' if adaptive else ''}"


def summary_rows(run: Run, window: float = 3e-6) -> list[tuple[str, str]]:
    """(quantity with unit, value) rows of a run: the figures of summary.json people look at,
    and the tip speeds and wave speeds of the report."""
    s = run.summary
    ws = run.wave_speeds
    tracks = run.tracks(window)
    ef = s.get("energy_final_J") or {}
    rows = [
        ("case", s.get("case", DASH)),
        ("model", _model_kind(s)),
        ("nodes", _num(s.get("nodes"))),
        ("bonds", _num(s.get("bonds"))),
        ("steps", _num(s.get("steps"))),
        ("time step [ns]", _num(s.get("dt_s"), 1e9)),
        ("end time [µs]", _num(s.get("end_time_s"), 1e6)),
        ("loop time [s]", _num(s.get("loop_time_s"))),
        ("wall time [s]", _num(s.get("wall_time_s"))),
        ("threads", _num(s.get("threads"))),
        ("bond updates [1e6/s]", _num(s.get("bond_updates_per_s"), 1e-6)),
        ("peak memory [MiB]", _num(s.get("peak_memory_MiB"))),
        (
            "PD nodes at t = 0 / at the end [%]",
            f"{_pct(s.get('pd_fraction_initial'))} / {_pct(s.get('pd_fraction_final'))}",
        ),
        *(
            [("nodes switched from FPM to PD", _num(s["switching"].get("switched_nodes")))]
            if isinstance(s.get("switching"), dict) and s["switching"].get("enabled")
            else []
        ),
        ("crack initiation [µs]", _num(s.get("initiation_time_s"), 1e6)),
        (
            "branching point x, y [mm]",
            f"{_num(s.get('branching_x_m'), 1e3)}, {_num(s.get('branching_y_m'), 1e3)}",
        ),
        ("branching time [µs]", _num(s.get("branching_time_s"), 1e6)),
        ("crack tips at the end (x, y) [mm]", _tips(s.get("tips_final"))),
        ("mean tip speed, initiation + 2 µs to branching [m/s]", _num(run.mean_speed_before_branching())),
        (f"peak tip speed, {window * 1e6:.3g} µs window [m/s]", _num(_peak_speed(tracks))),
        ("Rayleigh speed c_R [m/s]", _num(ws.rayleigh if ws else None, digits=4)),
        ("dilatational speed c_d [m/s]", _num(ws.dilatational if ws else None, digits=4)),
        (
            "energy at the end: kinetic / elastic / work / dissipated [mJ]",
            " / ".join(_num(ef.get(k), 1e3) for k in ("kinetic", "elastic", "external_work", "dissipated")),
        ),
        ("largest energy balance error [% of the work]", _num(_max_balance_error(run), 100, 2)),
    ]
    return [(k, str(v)) for k, v in rows]


COMPARE_COLUMNS = (
    ("model", "model"),
    ("pd_start", "PD nodes at t = 0 [%]"),
    ("pd_end", "PD nodes at the end [%]"),
    ("loop", "loop time [s]"),
    ("speedup", "speed-up"),
    ("branch_x", "branching x [mm]"),
    ("branch_t", "branching t [µs]"),
)


def compare_table(runs: list[Run]) -> list[dict]:
    """One row per run, as formatted strings keyed by :data:`COMPARE_COLUMNS`; the speed-up is
    the first run's loop time over each run's (so the first run, the reference, has 1.00)."""
    ref = runs[0].summary.get("loop_time_s")
    rows = []
    for run in runs:
        s = run.summary
        loop = s.get("loop_time_s")
        speedup = ref / loop if ref and loop else None
        model = run.label if s.get("model") is None else f"{run.label} ({_model_kind(s)})"
        rows.append(
            {
                "model": model,
                "pd_start": _pct(s.get("pd_fraction_initial")),
                "pd_end": _pct(s.get("pd_fraction_final")),
                "loop": _num(loop),
                "speedup": DASH if speedup is None else f"{speedup:.2f}",
                "branch_x": _num(s.get("branching_x_m"), 1e3),
                "branch_t": _num(s.get("branching_time_s"), 1e6),
            }
        )
    return rows


# --- Documents ------------------------------------------------------------------------------
# A report is a list of blocks, rendered once as Markdown and once as HTML:
# ("h1" | "h2" | "p", text), ("table", header, rows), ("img", file name, caption),
# ("video", file name, caption).


def _markdown(blocks) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind == "h1":
            out.append(f"# {b[1]}")
        elif kind == "h2":
            out.append(f"## {b[1]}")
        elif kind == "p":
            out.append(b[1])
        elif kind == "table":
            header, rows = b[1], b[2]
            out.append("| " + " | ".join(header) + " |")
            out.append("|" + "|".join("---" for _ in header) + "|")
            out.extend("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows)
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})")
        elif kind == "video":
            out.append(f"[{b[2]}]({b[1]})")
        out.append("")
    return "\n".join(out)


_MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}


def _data_uri(path: Path) -> str:
    return f"data:{_MIME[path.suffix]};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _html(blocks, folder: Path, title: str) -> str:
    e = html.escape
    body = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "p"):
            body.append(f"<{kind}>{e(b[1])}</{kind}>")
        elif kind == "table":
            head = "".join(f"<th>{e(h)}</th>" for h in b[1])
            rows = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif kind == "img":
            body.append(
                f'<figure><img src="{_data_uri(folder / b[1])}" alt="{e(b[2])}">'
                f"<figcaption>{e(b[2])}</figcaption></figure>"
            )
        elif kind == "video":
            body.append(
                f'<figure><video controls loop src="{_data_uri(folder / b[1])}"></video>'
                f"<figcaption>{e(b[2])}</figcaption></figure>"
            )
    style = (
        "body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em;color:#111}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #999;padding:.25em .6em;"
        "text-align:left}th{background:#eee}img,video{max-width:100%}figure{margin:1.5em 0}"
        "figcaption{color:#555;font-size:.9em}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


# --- The report -----------------------------------------------------------------------------


def _save(fig, path: Path, files: list[Path]) -> str:
    fig.savefig(path)
    plot.plt.close(fig)
    files.append(path)
    return path.name


def _write_tip_csv(path: Path, tracks):
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "track", "label", "x_m", "y_m", "speed_m_per_s"])
        for k, tr in enumerate(tracks):
            for t, x, y, v in zip(tr.time, tr.x, tr.y, tr.speed):
                w.writerow(
                    [f"{t:.9e}", k, tr.label, f"{x:.6e}", f"{y:.6e}", "" if np.isnan(v) else f"{v:.1f}"]
                )


def write_report(
    out,
    compare=(),
    *,
    times=DEFAULT_TIMES,
    case=None,
    labels=None,
    animation: str = "auto",
    window: float = 3e-6,
    dest=None,
) -> Report:
    """Write the report of the run in ``out`` (and the comparison with the runs in ``compare``)
    into ``dest`` (default ``<out>/report``).

    ``times`` [s]: the damage snapshots (None: the last frame; each is the nearest frame).
    ``case``: a Case, case-file path or material dict for the wave speeds of runs whose
    summary.json does not carry the material. ``labels``: names of ``out`` and the ``compare``
    runs, in that order. ``animation``: "auto" (MP4 when ffmpeg is present, else GIF), "gif",
    "mp4" or "none". ``window`` [s]: the smoothing window of the tip speed.
    """
    paths = [out, *compare]
    if labels is not None and len(labels) != len(paths):
        raise ValueError(f"report: {len(labels)} labels for {len(paths)} runs")
    runs = [Run.of(p, case=case, label=labels[k] if labels else None) for k, p in enumerate(paths)]
    run = runs[0]
    folder = Path(dest) if dest is not None else run.dir / "report"
    folder.mkdir(parents=True, exist_ok=True)
    rep = Report(folder)
    files = rep.files
    s = run.summary
    version = s.get("peripoint_version", "")
    blocks: list[tuple] = [
        ("h1", f"Report: {run.label}"),
        (
            "p",
            f"Run folder {run.dir} (run made with peripoint {version or 'unknown'}); report written "
            f"{datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}.",
        ),
        ("h2", "Summary"),
        ("table", ("quantity", "value"), summary_rows(run, window)),
    ]
    if run.wave_speeds is None:
        blocks.append(
            (
                "p",
                "The material is not known (summary.json has no 'material'), so the wave speeds are "
                "missing: pass the case file with --case.",
            )
        )

    # Damage snapshots.
    blocks.append(("h2", "Damage"))
    if run.frames:
        done = set()
        for t in times:
            i = run.frame_index(t)
            if i in done:
                continue
            done.add(i)
            tf = run.frames[i].time
            name = _save(plot.damage(run, t=t), folder / f"damage_{tf * 1e6:05.1f}us.png", files)
            blocks.append(("img", name, f"Damage at t = {tf * 1e6:.1f} µs"))
        name = _save(plot.snapshots(run, times), folder / "snapshots.png", files)
        blocks.append(("img", name, "Damage snapshots"))
    else:
        blocks.append(("p", "No VTU series in the run folder (output.vtu = false): no damage maps."))

    # Crack tips.
    blocks.append(("h2", "Crack tips"))
    tracks = run.tracks(window)
    _write_tip_csv(folder / "tip_speed.csv", tracks)
    files.append(folder / "tip_speed.csv")
    name = _save(plot.tip_position(run), folder / "tip_position.png", files)
    blocks.append(("img", name, "Crack-tip position"))
    name = _save(plot.tip_speed(run, window=window), folder / "tip_speed.png", files)
    blocks.append(
        (
            "p",
            f"Tip speed along the path, from straight-line fits of the tip position over {window * 1e6:.3g} µs "
            "windows (tip_speed.csv); each branch is its own track after branching.",
        )
    )
    blocks.append(("img", name, "Crack-tip speed"))

    # Energy.
    blocks.append(("h2", "Energy"))
    name = _save(plot.energy(run), folder / "energy.png", files)
    blocks.append(("img", name, "Energy"))

    if run.is_coupled:
        blocks.append(("h2", "PD nodes"))
        name = _save(plot.pd_fraction(run), folder / "pd_fraction.png", files)
        blocks.append(("img", name, "Share of PD nodes"))

    if animation != "none" and run.frames:
        blocks.append(("h2", "Animation"))
        fmt = plot.animation_format(animation)
        final = plot.animate(run, folder / f"damage.{fmt}", fmt=fmt)
        files.append(final)
        blocks.append(("video" if final.suffix == ".mp4" else "img", final.name, "Damage over time"))

    if len(runs) > 1:
        blocks.append(("h2", "Comparison"))
        rep.compare_rows = compare_table(runs)
        header = [h for _, h in COMPARE_COLUMNS]
        table = [[r[k] for k, _ in COMPARE_COLUMNS] for r in rep.compare_rows]
        with open(folder / "compare.csv", "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(table)
        files.append(folder / "compare.csv")
        blocks.append(("p", f"Speed-up: loop time of {runs[0].label} over the loop time of each run."))
        blocks.append(("table", header, table))
        for fn, title in (
            (plot.tip_position, "tip_position"),
            (lambda r: plot.tip_speed(r, window=window), "tip_speed"),
            (plot.energy, "energy"),
        ):
            name = _save(fn(runs), folder / f"compare_{title}.png", files)
            blocks.append(("img", name, f"Comparison: {title.replace('_', ' ')}"))
        if any(r.is_coupled for r in runs):
            name = _save(plot.pd_fraction(runs), folder / "compare_pd_fraction.png", files)
            blocks.append(("img", name, "Comparison: share of PD nodes"))

    rep.markdown = folder / "report.md"
    rep.markdown.write_text(_markdown(blocks), encoding="utf-8")
    rep.html = folder / "report.html"
    rep.html.write_text(_html(blocks, folder, f"Report: {run.label}"), encoding="utf-8")
    files.extend([rep.markdown, rep.html])
    return rep
