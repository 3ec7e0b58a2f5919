"""The damage picture (peripoint.picture): ticks, the raster on the node lattice and what the
PNG shows where."""

import numpy as np
from PIL import Image

from peripoint.picture import _distinct, damage_raster, nice_ticks, save_damage_png


def test_ticks_are_round_and_inside_the_range():
    assert nice_ticks(0.0, 100.0) == [0, 20, 40, 60, 80, 100]
    assert nice_ticks(-0.5, 40.5) == [0, 10, 20, 30, 40]
    assert np.allclose(nice_ticks(0.013, 0.05), np.arange(3, 11) * 0.005)
    assert nice_ticks(2.0, 2.0) == [2.0]


def test_the_distinct_values_are_those_of_np_unique():
    rng = np.random.default_rng(3)
    for values in (
        rng.integers(0, 20, 500) * 0.25,
        np.round(rng.random(800) * 40.0, 6),
        [2.0],
        [0.0, -0.0, 1.0],
    ):
        assert np.array_equal(_distinct(np.asarray(values)), np.unique(values))


def _lattice(nx, ny, dx, dy):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.column_stack([i.ravel() * dx, j.ravel() * dy])


def test_the_raster_puts_each_node_in_its_own_cell_on_a_lattice_of_unequal_steps():
    # The seed's 4242-node grid has dx = 1 mm and dy = 40/41 mm: rounding with one spacing for
    # both axes would merge or skip rows.
    pos = _lattice(101, 42, 1e-3, 40e-3 / 41)
    damage = np.arange(len(pos)) / len(pos)
    img, origin, steps = damage_raster(pos, damage, spacing=np.sqrt(1e-3 * 40e-3 / 41))
    assert img.shape == (42, 101)
    assert np.allclose(steps, (1e-3, 40e-3 / 41)) and origin == (0.0, 0.0)
    # Row 0 of the image is the top of the plate (largest y); every node appears once.
    assert img[0, 0] == damage[41 * 101] and img[-1, 0] == damage[0] and img[-1, 100] == damage[100]
    assert np.array_equal(np.sort(img.ravel()), np.sort(damage))


def test_the_png_shows_the_damage_and_marks_the_tip_where_they_are(tmp_path):
    pos = _lattice(100, 40, 1e-3, 1e-3)
    damage = np.where((np.abs(pos[:, 1] - 20e-3) < 0.6e-3) & (pos[:, 0] < 50e-3), 1.0, 0.0)
    save_damage_png(tmp_path / "plain.png", pos, damage, 1e-3, "a straight crack")
    save_damage_png(tmp_path / "tip.png", pos, damage, 1e-3, "a straight crack", tips=[(50e-3, 20e-3)])
    rgb = np.asarray(Image.open(tmp_path / "plain.png").convert("RGB")).astype(int)
    grey = rgb.max(axis=2)  # black and dark grey only, not the red marks
    # The plate spans 1200 px (12 px per node); the crack is the one dark band of the plate.
    # (The frame's rows are dark across the whole plate, the crack's across half of it.)
    dark = (grey < 40).sum(axis=1)
    dark_rows = np.nonzero((dark > 300) & (dark < 1000))[0]
    assert len(dark_rows) == 12, dark_rows
    # The frame: the first row dark across more than the plate's width, its ends the plate's.
    frame = np.nonzero(grey[np.nonzero(dark >= 1200)[0][0]] < 40)[0]
    left, right = frame.min() + 1, frame.min() + 1200
    crack = np.nonzero(grey[dark_rows[6], left:right] < 40)[0]
    # Nodes 0 to 49 (x < 50 mm), 12 px each: 600 px of crack from the plate's left edge.
    assert crack.min() == 0 and crack.max() == 599 and len(crack) == 600
    rgb = np.asarray(Image.open(tmp_path / "tip.png").convert("RGB")).astype(int)
    red = (rgb[:, :, 0] > 180) & (rgb[:, :, 1] < 80) & (rgb[:, :, 2] < 80)
    ys, xs = np.nonzero(red[:, left:right])
    ring = xs > 300  # the tip marker, not the legend's text at the top left
    # The tip circle is centred on x = 50 mm, the centre of node 50, whose cell spans
    # 49.5 to 50.5 mm: pixel 50.5 x 12 = 606 from the plate's edge at -0.5 mm; and on the band.
    assert abs(np.median(xs[ring]) - 606) <= 1
    assert abs(np.median(ys[ring]) - dark_rows.mean()) <= 2
