"""Reading a finished run back: summary.json, the CSV time series and the VTU series of an
output folder, the material's wave speeds, and crack-tip tracks with their smoothed speed.

Plain numpy, no plotting: :mod:`peripoint.plot` draws from a :class:`Run`, and
:mod:`peripoint.report` writes the pictures of one or several runs into a report folder.
Units are SI throughout (m, s, m/s, J); only the figures convert to mm and µs.
"""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import PeripointError
from .output import read_frame

# Speed limit used to link crack tips from one sample to the next when the material (and so the
# dilatational speed) is unknown: above c_d of any brittle solid we model (glass ~5.7 km/s).
_FALLBACK_MAX_SPEED = 6000.0
# A tip missing for up to this many samples (the analysis dropped a branch for a moment) may
# still continue its track.
_TRACK_GAP_SAMPLES = 2
# Shortest span of samples, as a fraction of the window, over which a tip speed is fitted.
_MIN_SPAN = 2.0 / 3.0


# --- Wave speeds -------------------------------------------------------------------------------


@dataclass(frozen=True)
class WaveSpeeds:
    """Elastic wave speeds [m/s] of an isotropic material (2D, or a 3D body's bulk waves)."""

    dilatational: float  # c_d (P wave)
    shear: float  # c_s (S wave)
    rayleigh: float  # c_R (surface wave, the limit of a mode-I crack's speed)


def wave_speeds(E: float, nu: float, density: float, plane: str = "stress") -> WaveSpeeds:
    """c_d, c_s and c_R for plane stress, plane strain or a 3D body (`plane` = "3d").

    Plane stress: c_d = sqrt(E / (rho (1 - nu^2))); plane strain and 3D (the bulk P wave):
    c_d = sqrt(E (1 - nu) / (rho (1 + nu)(1 - 2 nu))); all c_s = sqrt(E / (2 rho (1 + nu))).
    c_R is the root in (0, c_s) of the Rayleigh equation
    (2 - xi^2)^2 = 4 sqrt(1 - xi^2) sqrt(1 - (c_s/c_d)^2 xi^2), xi = c / c_s
    (Graff, Wave Motion in Elastic Solids, 1975, sec. 6.3). For Duran 50 in plane stress, the
    glass of the Ha & Bobaru (2010) benchmark with the bond-based nu (E = 65 GPa, nu = 1/3,
    rho = 2235 kg/m^3), this gives 5720, 3302 and 3036 m/s.
    """
    if plane in ("strain", "3d"):
        cd = math.sqrt(E * (1 - nu) / (density * (1 + nu) * (1 - 2 * nu)))
    else:
        cd = math.sqrt(E / (density * (1 - nu**2)))
    cs = math.sqrt(E / (2 * density * (1 + nu)))
    k2 = (cs / cd) ** 2

    # Squared (both sides are >= 0 for xi < 1) and divided by its trivial root xi = 0, the
    # Rayleigh equation is the cubic g(eta) = 0 in eta = xi^2 below. g(0) = -16 (1 - k2) < 0 and
    # g(1) = 1, so (0, 1) brackets its one root for every solid, auxetic ones in plane stress
    # included (there k2 -> 1 and c_R / c_s -> 0 as nu -> -1). xtol 1e-16 and brentq's default
    # rtol (4 eps) pin eta to a few ulps: c_R to ~1e-11 m/s.
    def g(eta):
        return eta**3 - 8 * eta**2 + (24 - 16 * k2) * eta - 16 * (1 - k2)

    # scipy.optimize is imported here, not at the top: plot imports this module in every run,
    # and that import would add a third of a second to each.
    from scipy.optimize import brentq

    xi = math.sqrt(brentq(g, 0.0, 1.0, xtol=1e-16))
    return WaveSpeeds(cd, cs, xi * cs)


def von_mises(stress):
    """Von Mises stress [Pa]: plane, from (s_xx, s_yy, s_xy); 3D, from (s_xx, s_yy, s_zz,
    s_yz, s_xz, s_xy)."""
    if stress.shape[1] == 6:
        sx, sy, sz, tyz, txz, txy = stress.T
        return np.sqrt(
            0.5 * ((sx - sy) ** 2 + (sy - sz) ** 2 + (sz - sx) ** 2) + 3 * (tyz**2 + txz**2 + txy**2)
        )
    sx, sy, txy = stress[:, 0], stress[:, 1], stress[:, 2]
    return np.sqrt(sx**2 - sx * sy + sy**2 + 3 * txy**2)


# --- Crack-tip tracks --------------------------------------------------------------------------


@dataclass
class Track:
    """One crack tip followed through time: ``time`` [s], ``x``, ``y`` [m], its ``speed`` [m/s]
    along the path (NaN where the window holds too few samples) and a ``label``."""

    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    label: str = ""
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0))


def link_tips(samples, spacing: float, max_speed: float = _FALLBACK_MAX_SPEED) -> list[Track]:
    """Follow the tips of ``samples`` (``[(t, [(x, y), ...]), ...]``, time ascending) through
    time.

    At each sample, tips are matched to the open tracks greedily, nearest pair first. A pair
    links when the tip is at most ``max_speed x (elapsed time) + 3 spacing`` from the track's
    last point (the tip positions are node positions, so they jump by a few spacings when the
    analysis moves the tip from one node to another). A track not continued for
    ``_TRACK_GAP_SAMPLES`` samples closes; a tip left over starts a new track. After a branching
    the main crack's track thus continues along one branch and each other branch starts its own.
    """
    tracks: list[list[tuple[float, float, float]]] = []
    last_seen: list[int] = []  # sample index at which each track last got a point
    for k, (t, tips) in enumerate(samples):
        open_ = [i for i, s in enumerate(last_seen) if k - s <= _TRACK_GAP_SAMPLES]
        pairs = []
        for j, (x, y) in enumerate(tips):
            for i in open_:
                tl, xl, yl = tracks[i][-1]
                d = math.hypot(x - xl, y - yl)
                if d <= max_speed * (t - tl) + 3 * spacing:
                    pairs.append((d, i, j))
        used_tracks, used_tips = set(), set()
        for _, i, j in sorted(pairs):
            if i in used_tracks or j in used_tips:
                continue
            used_tracks.add(i)
            used_tips.add(j)
            tracks[i].append((t, *tips[j]))
            last_seen[i] = k
        for j, (x, y) in enumerate(tips):
            if j not in used_tips:
                tracks.append([(t, x, y)])
                last_seen.append(k)
    out = []
    for pts in tracks:
        a = np.array(pts, dtype=float)
        out.append(Track(a[:, 0], a[:, 1], a[:, 2]))
    return out


def windowed_speed(time, x, y, window: float) -> np.ndarray:
    """Speed along the path [m/s] at each sample: the slopes of straight lines fitted by least
    squares to x(t) and y(t) over the samples within ``window / 2`` of it, combined as
    hypot(dx/dt, dy/dt). Tip positions sit on nodes, so the raw differences between samples
    jump by a spacing per sample interval (2 km/s for 1 mm in 0.5 µs); a window of a few
    microseconds (3 µs, say) averages that out. NaN where the window holds fewer than 3 samples
    or spans less than two thirds of its width: the first and last samples of a track, where
    only half a window exists and one grid step weighs double."""
    t = np.asarray(time, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    v = np.full(len(t), np.nan)
    eps = 1e-9 * window
    for i, ti in enumerate(t):
        m = np.abs(t - ti) <= 0.5 * window + eps
        if m.sum() < 3 or np.ptp(t[m]) < _MIN_SPAN * window - eps:
            continue
        slope_x, slope_y = np.polyfit(t[m], np.column_stack((x[m], y[m])), 1)[0]
        v[i] = math.hypot(slope_x, slope_y)
    return v


def _label_tracks(tracks: list[Track], t_end: float, t_branch: float | None):
    """Name the tracks: one track is 'crack tip'; tracks still running at the end are the upper
    and lower (or numbered) branches; the main crack's track that turns into a branch says so."""
    if len(tracks) == 1:
        tracks[0].label = "crack tip"
        return
    tol = 1e-12 + 1e-6 * max(t_end, 0.0)
    alive = sorted((tr for tr in tracks if tr.time[-1] >= t_end - tol), key=lambda tr: -tr.y[-1])
    for k, tr in enumerate(alive):
        if len(alive) == 2:
            tr.label = ("upper", "lower")[k] + " branch"
        else:
            tr.label = f"branch {k + 1}"
        if t_branch is not None and tr.time[0] < t_branch:
            tr.label = "main crack, then " + tr.label
    for tr in tracks:
        if not tr.label:
            tr.label = f"tip ending at {tr.time[-1] * 1e6:.1f} µs"


# --- A run's output folder ---------------------------------------------------------------------


def _read_csv(path: Path) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        return None
    header, body = rows[0], rows[1:]
    cols = list(zip(*body)) if body else [() for _ in header]
    return {h: np.array(c, dtype=float) for h, c in zip(header, cols)}


def _material_of(case) -> dict | None:
    """The [material] table of a Case, a case-file path or a dict (a dict may already be the
    [material] table)."""
    if case is None:
        return None
    if isinstance(case, (str, Path)):
        from .case import load_case

        case = load_case(case)
    if isinstance(case, dict):
        material = case.get("material", case)
        # [[material]] entries: the first is the body's.
        return material[0] if isinstance(material, list) and material else material
    return case.material.model_dump()


@dataclass
class Frame:
    """One VTU frame of the series: its time [s] and file."""

    time: float
    file: Path


class Run:
    """The output folder of one run, read lazily.

    The material (for the wave speeds) is the first found of: summary.json's ``material``
    (E, nu, density, plane); ``case``, a :class:`peripoint.Case`, a case-file path or such a
    dict; the case file that summary.json names (``case_file``); a single ``*.toml`` in the
    folder.
    ``label`` names the run in comparison figures (default: the case name).
    """

    def __init__(self, out_dir, case=None, label: str | None = None):
        self.dir = Path(out_dir)
        if not self.dir.is_dir():
            raise PeripointError(f"report: {self.dir} is not a folder (give the --out folder of a run)")
        path = self.dir / "summary.json"
        if not path.exists():
            raise PeripointError(
                f"report: {path} is missing; is {self.dir} the output folder of a finished run?"
            )
        self.summary: dict = json.loads(path.read_text(encoding="utf-8"))
        self._case = case
        self.label = label or self.summary.get("case") or self.dir.name
        self._frames: dict[int, dict[str, np.ndarray]] = {}

    @classmethod
    def of(cls, out, **kwargs) -> Run:
        """``out`` itself if it is a Run, else ``Run(out, **kwargs)``."""
        return out if isinstance(out, Run) else cls(out, **kwargs)

    # summary ------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.summary.get("case") or self.dir.name

    @property
    def spacing(self) -> float:
        """In-plane grid spacing [m]: sqrt(dx dy) from summary.json, else from the first frame."""
        sp = self.summary.get("spacing_m")
        if isinstance(sp, (list, tuple)) and sp:
            return float(math.sqrt(abs(sp[0] * sp[min(1, len(sp) - 1)])))
        if isinstance(sp, (int, float)):
            return float(sp)
        if self.frames:
            pts = self.frame(0)["points"]
            return float(np.sqrt(np.prod([grid_step(pts[:, 0]), grid_step(pts[:, 1])])))
        return 1e-3

    @property
    def branching_time(self) -> float | None:
        return self.summary.get("branching_time_s")

    @property
    def is_coupled(self) -> bool:
        """True for bodies with both PD and FPM nodes at some time (coupled or adaptive)."""
        if self.summary.get("model") in ("coupled", "adaptive"):
            return True
        f = self.pd_fraction
        if f is not None and len(f[1]):
            return bool(((f[1] > 0) & (f[1] < 1)).any() or np.ptp(f[1]) > 0)
        return False

    # material -----------------------------------------------------------------------------
    @cached_property
    def material(self) -> dict | None:
        """E [Pa], nu, density [kg/m^3], plane, from the first source that has them."""
        candidates = [lambda: self.summary.get("material"), lambda: _material_of(self._case)]
        cf = self.summary.get("case_file")
        if cf:
            candidates.append(lambda: _material_of(cf) if Path(cf).exists() else None)
        tomls = sorted(self.dir.glob("*.toml"))
        if len(tomls) == 1:
            candidates.append(lambda: _material_of(tomls[0]))
        for get in candidates:
            m = get()
            if m and all(k in m for k in ("E", "density")):
                return {"nu": 1.0 / 3.0, "plane": "stress", **m}
        return None

    @cached_property
    def wave_speeds(self) -> WaveSpeeds | None:
        m = self.material
        if m is None:
            return None
        # A 3D body's material has no plane (None): its waves are the bulk ones.
        return wave_speeds(float(m["E"]), float(m["nu"]), float(m["density"]), m.get("plane") or "3d")

    # time series --------------------------------------------------------------------------
    @cached_property
    def energy(self) -> dict[str, np.ndarray] | None:
        """Columns of energy.csv (time_s, kinetic_J, elastic_J, external_work_J, dissipated_J,
        balance_error_J, ...), or None."""
        return _read_csv(self.dir / "energy.csv")

    @cached_property
    def pd_fraction(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(time [s], PD fraction) from pd_fraction.csv, or None."""
        d = _read_csv(self.dir / "pd_fraction.csv")
        if d is None or "pd_fraction" not in d:
            return None
        return d["time_s"], d["pd_fraction"]

    @cached_property
    def tip_samples(self) -> list[tuple[float, list[tuple[float, float]]]]:
        """crack_tip.csv as ``[(t, [(x, y), ...]), ...]`` (samples without a tip are absent)."""
        path = self.dir / "crack_tip.csv"
        if not path.exists():
            return []
        samples: dict[float, list[tuple[int, float, float]]] = {}
        with open(path, newline="", encoding="utf-8") as f:
            for r in csv.DictReader(f):
                samples.setdefault(float(r["time_s"]), []).append(
                    (int(r["tip"]), float(r["x_m"]), float(r["y_m"]))
                )
        return [(t, [(x, y) for _, x, y in sorted(v)]) for t, v in sorted(samples.items())]

    def tracks(self, window: float = 3e-6) -> list[Track]:
        """The crack tips as tracks, labelled, each with its speed smoothed over ``window`` [s]
        (see :func:`windowed_speed`)."""
        ws = self.wave_speeds
        max_speed = ws.dilatational if ws else _FALLBACK_MAX_SPEED
        tracks = link_tips(self.tip_samples, self.spacing, max_speed)
        t_end = self.summary.get("end_time_s")
        if t_end is None:
            t_end = self.tip_samples[-1][0] if self.tip_samples else 0.0
        _label_tracks(tracks, t_end, self.branching_time)
        for tr in tracks:
            tr.speed = windowed_speed(tr.time, tr.x, tr.y, window)
        return tracks

    def mean_speed_before_branching(self, delay: float = 2e-6) -> float | None:
        """Mean speed of the main tip along x from initiation + ``delay`` to the branching time
        [m/s]: the slope of a least-squares line through its x(t) samples in that interval
        (the branching sample excluded). Tip positions sit on nodes; a line through all samples
        averages that quantisation out, where the two end samples alone would carry it whole
        (a spacing at each end). Times compare to within 1 ns: the CSV holds them rounded."""
        t0, tb = self.summary.get("initiation_time_s"), self.branching_time
        samples = [(t, tips[0][0]) for t, tips in self.tip_samples if tips]
        if t0 is None or tb is None or not samples:
            return None
        t = np.array([s[0] for s in samples])
        x = np.array([s[1] for s in samples])
        fit = (t >= t0 + delay - 1e-9) & (t < tb - 1e-9)
        if fit.sum() < 2:
            return None
        return float(np.polyfit(t[fit], x[fit], 1)[0])

    # frames -------------------------------------------------------------------------------
    @cached_property
    def frames(self) -> list[Frame]:
        """The VTU frames listed in the .pvd (the one named after the case if several)."""
        pvds = sorted(self.dir.glob("*.pvd"))
        if not pvds:
            return []
        named = [p for p in pvds if p.stem == self.name]
        root = ET.parse((named or pvds)[0]).getroot()
        frames = [Frame(float(d.get("timestep")), self.dir / d.get("file")) for d in root.iter("DataSet")]
        return sorted((f for f in frames if f.file.exists()), key=lambda f: f.time)

    def frame_index(self, t: float | None) -> int:
        """Index of the frame nearest to time ``t`` [s]; None: the last frame."""
        if not self.frames:
            raise PeripointError(f"report: {self.dir} has no VTU series (the run had output.vtu = false)")
        if t is None:
            return len(self.frames) - 1
        return int(np.argmin([abs(f.time - t) for f in self.frames]))

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """Frame ``i`` as arrays: points (N, 2) [m], damage (N,), node_kind (N,) (0 = PD,
        1 = FPM), time [s] (0-d). A 3D body is seen in the (x, y) plane, as its crack is
        measured: one point per column of nodes, ``damage`` the largest through the thickness,
        ``damage_mid`` that of the layer nearest the mid-plane, at ``mid_z`` [m]."""
        if i not in self._frames:
            f = self.frames[i]
            points, pd = read_frame(f.file)
            n = len(points)
            frame = {
                "points": np.asarray(points[:, :2], dtype=float),
                "damage": np.asarray(pd.get("damage", np.zeros(n)), dtype=float).reshape(-1),
                "node_kind": np.asarray(pd.get("node_kind", np.zeros(n)), dtype=int).reshape(-1),
                "time": np.asarray(f.time),
            }
            z = np.asarray(points[:, 2], dtype=float)
            if n and np.ptp(z) > 0:
                frame = _columns(frame, z)
            self._frames[i] = frame
        return self._frames[i]

    def tips_at(self, t: float) -> list[tuple[float, float]]:
        """The crack tips of the crack_tip.csv sample at time ``t`` (within 1 ns), else []."""
        for ts, tips in self.tip_samples:
            if abs(ts - t) <= 1e-9:
                return tips
        return []


def _columns(frame: dict, z: np.ndarray) -> dict:
    """A 3D frame in the (x, y) plane: the nodes grouped into columns of equal (x, y) (to a
    millionth of the spacing); per column the largest damage, the damage of the layer nearest
    the mid-plane, and the PD kind if any of its nodes is PD."""
    xy = frame["points"]
    h = grid_step(xy[:, 0])
    key = np.round(xy / (1e-6 * h)).astype(np.int64)
    _, first, column = np.unique(key, axis=0, return_index=True, return_inverse=True)
    column = column.reshape(-1)
    layers = np.unique(np.round(z, 12))
    mid_z = layers[np.argmin(np.abs(layers - 0.5 * (z.min() + z.max())))]
    largest = np.zeros(len(first))
    np.maximum.at(largest, column, frame["damage"])
    mid = np.zeros(len(first))
    on_mid = np.abs(z - mid_z) <= 1e-9 * h
    mid[column[on_mid]] = frame["damage"][on_mid]
    kind = np.ones(len(first), dtype=int)
    np.minimum.at(kind, column, frame["node_kind"])
    return {
        **frame,
        "points": xy[first],
        "damage": largest,
        "damage_mid": mid,
        "mid_z": np.asarray(mid_z),
        "node_kind": kind,
    }


def grid_step(values: np.ndarray) -> float:
    """Smallest gap between distinct coordinate values [m] (the grid step along that axis)."""
    u = np.unique(np.round(values, 12))
    d = np.diff(u)
    return float(d.min()) if len(d) else 1e-3
