"""Draws docs/frames.png: the camera frame F_c, the image's pixel axes and the object's base frame F_o.

Run ``.venv/bin/python docs/scripts/frames_figure.py`` to redraw it (the PNG is committed; ``make docs``
does not redraw it). The geometry is the package's conventions (docs/concepts/conventions.md): F_c is
the optical frame (x right, y down, z forward), pixels (u, v) start at the top-left pixel's centre,
and the estimate is the pose of F_o in F_c.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _axes(ax, origin, rotation, length, label, colours=("tab:red", "tab:green", "tab:blue")) -> None:
    """Draw a frame's x, y, z axes (rotation's columns) from origin."""
    for k, name in enumerate("xyz"):
        tip = origin + length * rotation[:, k]
        ax.quiver(*origin, *(tip - origin), color=colours[k], arrow_length_ratio=0.15, linewidth=2)
        ax.text(*(origin + 1.15 * length * rotation[:, k]), f"{name}", color=colours[k], fontsize=11)
    ax.text(*(origin + np.array([-0.07, 0.0, 0.03])), label, fontsize=13, weight="bold")


def draw(out: Path) -> None:
    """Draw the figure into ``out``."""
    fig = plt.figure(figsize=(9, 6.2))
    ax = fig.add_subplot(projection="3d")
    # Plot coordinates are the camera's with y down: show them so that "down" is down on the page.
    # A point (x, y, z) of F_c is plotted at (x, z, -y).
    P = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)

    def plot_point(p):
        return P @ np.asarray(p, dtype=float)

    # the camera frame
    _axes(ax, plot_point([0, 0, 0]), P @ np.eye(3), 0.18, "F_c")
    # the image plane at a small depth, with pixel axes u (right) and v (down) from its top-left corner
    f, w, h = 0.25, 0.32, 0.24
    corners = [[-w / 2, -h / 2, f], [w / 2, -h / 2, f], [w / 2, h / 2, f], [-w / 2, h / 2, f], [-w / 2, -h / 2, f]]
    xs, ys, zs = np.array([plot_point(c) for c in corners]).T
    ax.plot(xs, ys, zs, color="0.4")
    top_left = plot_point(corners[0])
    ax.quiver(*top_left, *(plot_point([0.12, 0, 0])), color="tab:purple", arrow_length_ratio=0.2, linewidth=2)
    ax.quiver(*top_left, *(plot_point([0, 0.09, 0])), color="tab:purple", arrow_length_ratio=0.2, linewidth=2)
    ax.text(*(top_left + plot_point([0.13, -0.01, 0])), "u", color="tab:purple", fontsize=11)
    ax.text(*(top_left + plot_point([-0.03, 0.1, 0])), "v", color="tab:purple", fontsize=11)
    ax.text(*(top_left + plot_point([0.0, -0.03, 0])), "(0, 0): centre of the top-left pixel", fontsize=8)
    # the object's base frame F_o, at (position, rotation) in F_c: what the estimate's x..qw are
    position = np.array([0.05, 0.08, 0.75])
    angle = np.deg2rad(30)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    origin = plot_point(position)
    _axes(ax, origin, P @ R, 0.2, "F_o")
    ax.plot(*np.array([plot_point([0, 0, 0]), origin]).T, "k--", linewidth=1)
    ax.text(
        *(0.55 * origin + plot_point([0.0, 0.2, 0])),
        "pose of F_o in F_c:\nposition (x, y, z),\nquaternion (qx, qy, qz, qw)",
        fontsize=9,
    )
    # a ring on the object: its centre and outward normal, and its projection's ray
    ring_centre = position + R @ np.array([-0.05, -0.2, -0.02])
    normal = R @ np.array([0, 0, -1.0])
    t = np.linspace(0, 2 * np.pi, 60)
    u_axis, v_axis = R @ np.array([1.0, 0, 0]), R @ np.array([0, 1.0, 0])
    for radius in (0.04, 0.016):
        circle = np.array([plot_point(ring_centre + radius * (np.cos(a) * u_axis + np.sin(a) * v_axis)) for a in t])
        ax.plot(*circle.T, color="black", linewidth=2)
    c = plot_point(ring_centre)
    ax.quiver(*c, *(P @ (0.1 * normal)), color="tab:orange", arrow_length_ratio=0.2, linewidth=2)
    ax.text(*(c + plot_point([-0.17, -0.05, 0])), "a ring: centre, normal", color="tab:orange", fontsize=9)
    pixel = ring_centre * f / ring_centre[2]
    ax.plot(*np.array([plot_point([0, 0, 0]), c]).T, color="tab:orange", linewidth=0.8)
    ax.scatter(*plot_point(pixel), color="tab:orange", s=15)
    ax.text(*(plot_point(pixel) + plot_point([0.01, 0.02, 0])), "(u, v)", color="tab:orange", fontsize=9)
    ax.set_xlabel("x of F_c [m]")
    ax.set_ylabel("z of F_c (optical axis) [m]")
    ax.set_zlabel("-y of F_c [m]")
    ax.set_xlim(-0.25, 0.35)
    ax.set_ylim(0, 0.9)
    ax.set_zlim(-0.3, 0.2)
    ax.set_box_aspect((0.6, 0.9, 0.5))
    ax.view_init(elev=18, azim=-62)
    ax.set_title("F_c: x right, y down, z forward; the estimate is F_o in F_c, then the joints")
    fig.subplots_adjust(left=0, right=0.95, bottom=0.02, top=0.95)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    """Command line: ``--out PNG`` (default docs/frames.png)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent.parent / "frames.png")
    draw(parser.parse_args().out)


if __name__ == "__main__":
    main()
