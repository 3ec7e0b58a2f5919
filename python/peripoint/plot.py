"""Pictures of a run (matplotlib). Functions return figures so notebook users can restyle them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # file output only; no display needed
import matplotlib.pyplot as plt
import numpy as np


def damage_figure(positions, damage, spacing, title="", tips=(), branch_point=None):
    """Damage map with axes in mm; 'gray_r' reads in grey scale as well as in colour."""
    x, y = positions[:, 0] * 1e3, positions[:, 1] * 1e3
    w = x.max() - x.min()
    h = y.max() - y.min()
    fig, ax = plt.subplots(figsize=(8, 8 * h / w + 1.0), dpi=150)
    # Marker area matched to the node spacing so the map looks continuous.
    pts_per_mm = fig.get_figwidth() * 72 * 0.8 / w
    size = (spacing * 1e3 * pts_per_mm) ** 2
    sc = ax.scatter(x, y, c=damage, s=size, marker="s", cmap="gray_r", vmin=0, vmax=1, linewidths=0)
    for k, (tx, ty) in enumerate(tips):
        ax.plot(
            tx * 1e3, ty * 1e3, "o", mfc="none", mec="tab:red", ms=8, label="crack tip" if k == 0 else None
        )
    if branch_point is not None:
        ax.plot(
            branch_point[0] * 1e3,
            branch_point[1] * 1e3,
            "x",
            color="tab:blue",
            ms=9,
            mew=2,
            label="branch point",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    fig.colorbar(sc, ax=ax, label="damage φ", shrink=0.8)
    if len(tips) or branch_point is not None:
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def save_damage_png(path, *args, **kwargs):
    fig = damage_figure(*args, **kwargs)
    fig.savefig(path)
    plt.close(fig)


def field_figure(
    positions, values, spacing, title="", label="", cmap="viridis", displacement=None, scale=0.0, vmax=None
):
    """A nodal scalar field on the (optionally deformed, `scale` x displacement) body, axes in mm."""
    p = positions if displacement is None else positions + scale * displacement
    x, y = p[:, 0] * 1e3, p[:, 1] * 1e3
    w = max(x.max() - x.min(), 1e-9)
    h = max(y.max() - y.min(), 1e-9)
    fig, ax = plt.subplots(figsize=(8, max(8 * h / w, 2.5) + 1.0), dpi=150)
    pts_per_mm = fig.get_figwidth() * 72 * 0.8 / w
    size = (spacing * 1e3 * pts_per_mm) ** 2
    sc = ax.scatter(x, y, c=values, s=size, marker="s", cmap=cmap, linewidths=0, vmax=vmax)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    fig.colorbar(sc, ax=ax, label=label, shrink=0.8, extend="max" if vmax is not None else "neither")
    fig.tight_layout()
    return fig


def von_mises(stress):
    """Plane von Mises stress from (s_xx, s_yy, s_xy) [Pa]."""
    sx, sy, txy = stress[:, 0], stress[:, 1], stress[:, 2]
    return np.sqrt(sx**2 - sx * sy + sy**2 + 3 * txy**2)


def save_stress_png(path, positions, stress, displacement, spacing, title=""):
    """Von Mises stress [MPa] on the deformed body (displacements magnified to 2 % of the size).
    The colour scale stops at the 99.5th percentile so that single-node peaks (crack tips,
    point supports) do not wash out the field."""
    umax = np.abs(displacement).max()
    size = np.ptp(positions, axis=0).max()
    scale = 0.02 * size / umax if umax > 0 else 0.0
    vm = von_mises(stress) / 1e6
    fig = field_figure(
        positions,
        vm,
        spacing,
        title + f" (displacement x {scale:.3g})",
        "von Mises stress [MPa]",
        "cividis",
        displacement,
        scale,
        vmax=float(np.percentile(vm, 99.5)),
    )
    fig.savefig(path)
    plt.close(fig)
