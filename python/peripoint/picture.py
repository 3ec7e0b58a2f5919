"""The damage picture a run writes (damage.png), drawn with Pillow alone.

A run draws one picture at its end; importing matplotlib and laying out a figure takes most of
a second, longer than the whole time loop of the seed's 4242-node models. Pillow imports in a
few hundredths of a second and the map is a raster of the node grid, so this module draws the
same content as :func:`peripoint.plot.damage_figure` directly: the damage of every node as one
block of pixels (white 0 to black 1; cells without a node, the holes of a body, pale blue), axes in mm with ticks, a colour bar, the crack tips and
the branching point. The figures of `peripoint report` and :mod:`peripoint.plot` stay with
matplotlib.
"""

from __future__ import annotations

import importlib.util
import math
from functools import cache
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

WIDTH = 1200  # pixels the plate spans at most
TIP = (214, 39, 40)  # matplotlib's tab:red and tab:blue, as in peripoint.plot
BRANCH = (31, 119, 180)
INK = (0, 0, 0)
PAPER = (255, 255, 255)
# Cells of the bounding box without a node (holes, cut-outs): a pale blue, off the grey scale of
# the damage, so that a hole never reads as undamaged material.
EMPTY = (196, 216, 238)


@cache
def _font_file() -> str | None:
    """DejaVu Sans from matplotlib's data (a dependency), found without importing matplotlib:
    it has the µ, φ, ○ and × the labels use; None if it is not there."""
    spec = importlib.util.find_spec("matplotlib")
    roots = (spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        font = Path(root) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if font.is_file():
            return str(font)
    return None


def _font(size: int):
    path = _font_file()
    return ImageFont.truetype(path, size) if path else ImageFont.load_default(size=size)


def nice_ticks(lo: float, hi: float, most: int = 8) -> list[float]:
    """Round tick values (1, 2 or 5 x 10^k apart) inside [lo, hi], at most `most` of them."""
    span = hi - lo
    if not span > 0:
        return [lo]
    raw = span / most
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9)
    return [k * step for k in range(first, math.floor(hi / step + 1e-9) + 1)]


def _label(value: float) -> str:
    return f"{value:.6g}"


def _distinct(values: np.ndarray) -> np.ndarray:
    """The distinct values, sorted: np.unique's answer, without the import of numpy.ma that
    np.unique makes on its first call in numpy 2.3 and later (some 13 ms, which no other part
    of a run needs)."""
    v = np.sort(values)
    return v[np.r_[True, v[1:] != v[:-1]]]


def damage_raster(positions: np.ndarray, damage: np.ndarray, spacing: float):
    """The damage as an image on the node lattice (rows from the top, columns; NaN where the
    lattice has no node: the holes and cut-outs of a body of any shape), the lattice origin
    (x0, y0) and its steps (dx, dy). A step is the extent over the whole lattice cells in it,
    counted in the smallest gap between distinct node coordinates (`spacing` along an axis with
    one of them); nodes off the lattice land on the nearest cell. Nodes on no lattice (off it by
    more than a hundredth of a step, or a lattice four times larger than the nodes: a mesh
    body's centroids) are drawn by `_scattered_raster`."""
    origin, steps, index = [], [], []
    for axis in (0, 1):
        c = positions[:, axis]
        lo, distinct = c.min(), _distinct(np.round(c / spacing, 6))
        # On a full lattice the cells are the distinct coordinates less one; a clipped one may
        # lack whole columns, which the smallest gap still measures.
        cells = round((distinct[-1] - distinct[0]) / np.diff(distinct).min()) if distinct.size > 1 else 0
        step = (c.max() - lo) / cells if cells else spacing
        origin.append(lo)
        steps.append(step)
        index.append(np.rint((c - lo) / step).astype(np.int64))
    ix, iy = index
    off = max(
        np.abs(i * st + o - positions[:, a]).max() / st
        for a, (i, st, o) in enumerate(zip(index, steps, origin))
    )
    if off > 0.01 or (ix.max() + 1) * (iy.max() + 1) > 4 * len(positions):
        return _scattered_raster(positions, damage, spacing)
    img = np.full((iy.max() + 1, ix.max() + 1), np.nan)
    img[iy.max() - iy, ix] = np.clip(np.nan_to_num(damage, nan=1.0), 0.0, 1.0)
    return img, tuple(origin), tuple(steps)


def _scattered_raster(positions: np.ndarray, damage: np.ndarray, spacing: float):
    """`damage_raster` of nodes on no lattice (a mesh body's cell centroids): pixels of half
    the mean spacing, each the damage of its nearest node, NaN where no node lies within one
    spacing (a cell's points lie within about one mean size of its centroid, so the body is
    covered; its drawn outline is off by up to half a cell)."""
    from scipy.spatial import cKDTree  # only for bodies on no lattice

    step = 0.5 * spacing
    lo, hi = positions[:, :2].min(axis=0), positions[:, :2].max(axis=0)
    cols, rows = (np.floor((hi - lo) / step).astype(np.int64) + 1).tolist()
    gx, gy = np.meshgrid(lo[0] + step * np.arange(cols), lo[1] + step * np.arange(rows)[::-1])
    dist, nearest = cKDTree(positions[:, :2]).query(
        np.column_stack([gx.ravel(), gy.ravel()]), distance_upper_bound=spacing
    )
    values = np.clip(np.nan_to_num(np.asarray(damage, dtype=float), nan=1.0), 0.0, 1.0)
    img = np.full(rows * cols, np.nan)
    hit = np.isfinite(dist)
    img[hit] = values[nearest[hit]]
    return img.reshape(rows, cols), (float(lo[0]), float(lo[1])), (step, step)


def save_damage_png(path, positions, damage, spacing, title="", tips=(), branch_point=None):
    """Write the damage map of the nodes (positions [m], damage in [0, 1]) to `path` (PNG)."""
    img, (x0, y0), (dx, dy) = damage_raster(np.asarray(positions), np.asarray(damage), spacing)
    rows, cols = img.shape
    block = max(1, WIDTH // cols)
    w, h = cols * block, max(1, round(rows * block * dy / dx))
    empty = np.isnan(img)
    grey = np.rint(255.0 * (1.0 - np.nan_to_num(img))).astype(np.uint8)
    pixels = np.where(empty[..., None], np.array(EMPTY, dtype=np.uint8), grey[..., None])
    plate = Image.fromarray(pixels, mode="RGB").resize((w, h), Image.Resampling.NEAREST)
    font, small = _font(15), _font(13)
    left, top, bar = 80, 50, 24
    canvas = Image.new("RGB", (left + w + 40 + bar + 70, top + h + 60), PAPER)
    canvas.paste(plate, (left, top))
    draw = ImageDraw.Draw(canvas)
    draw.rectangle((left - 1, top - 1, left + w, top + h), outline=INK)

    # Node (i, j) covers [x0 + (i - 1/2) dx, x0 + (i + 1/2) dx] and the same in y.
    mm = 1e3
    edge_x, edge_y = (x0 - 0.5 * dx) * mm, (y0 - 0.5 * dy) * mm
    per_mm_x, per_mm_y = w / (cols * dx * mm), h / (rows * dy * mm)

    def px(xm: float) -> float:
        return left + (xm - edge_x) * per_mm_x

    def py(ym: float) -> float:
        return top + h - (ym - edge_y) * per_mm_y

    for t in nice_ticks(edge_x, edge_x + w / per_mm_x):
        u = px(t)
        draw.line((u, top + h, u, top + h + 5), fill=INK)
        draw.text((u, top + h + 7), _label(t), fill=INK, font=small, anchor="mt")
    for t in nice_ticks(edge_y, edge_y + h / per_mm_y):
        v = py(t)
        draw.line((left - 5, v, left, v), fill=INK)
        draw.text((left - 8, v), _label(t), fill=INK, font=small, anchor="rm")
    draw.text((left + w / 2, top + h + 28), "x [mm]", fill=INK, font=font, anchor="mt")
    ylabel = Image.new("RGB", (80, 22), PAPER)
    ImageDraw.Draw(ylabel).text((40, 11), "y [mm]", fill=INK, font=font, anchor="mm")
    canvas.paste(ylabel.rotate(90, expand=True), (4, top + h // 2 - 40))
    draw.text((left + w / 2, top / 2), title, fill=INK, font=font, anchor="mm")

    # The colour bar: damage 0 (white) at the bottom to 1 (black) at the top.
    bx = left + w + 40
    ramp = np.linspace(0, 255, h).astype(np.uint8)[:, None].repeat(bar, axis=1)
    canvas.paste(Image.fromarray(ramp, mode="L").convert("RGB"), (bx, top))
    draw.rectangle((bx - 1, top - 1, bx + bar, top + h), outline=INK)
    for t in (0.0, 0.25, 0.5, 0.75, 1.0):
        v = top + h - t * (h - 1)
        draw.line((bx + bar, v, bx + bar + 4, v), fill=INK)
        draw.text((bx + bar + 7, v), _label(t), fill=INK, font=small, anchor="lm")
    draw.text((bx + bar / 2, top - 8), "damage φ", fill=INK, font=small, anchor="md")

    for tx, ty in tips:
        u, v = px(tx * mm), py(ty * mm)
        draw.ellipse((u - 8, v - 8, u + 8, v + 8), outline=TIP, width=2)
    if branch_point is not None:
        u, v = px(branch_point[0] * mm), py(branch_point[1] * mm)
        draw.line((u - 7, v - 7, u + 7, v + 7), fill=BRANCH, width=3)
        draw.line((u - 7, v + 7, u + 7, v - 7), fill=BRANCH, width=3)
    legend = [("○ crack tip", TIP)] if len(tips) else []
    legend += [("× branch point", BRANCH)] if branch_point is not None else []
    for k, (text, colour) in enumerate(legend):
        draw.text((left + 8, top + 6 + 18 * k), text, fill=colour, font=small)
    if empty.any():
        # Below the plate, right: the swatch of the cells without material.
        u, v = left + w - 110, top + h + 30
        draw.rectangle((u, v, u + 14, v + 14), fill=EMPTY, outline=INK)
        draw.text((u + 20, v + 7), "no material", fill=INK, font=small, anchor="lm")
    # The fastest zlib level: the picture is flat grey, white and black, which compresses well anyway.
    canvas.save(path, compress_level=1)
