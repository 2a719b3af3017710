"""The paper's figures (Fig. 3-7) from estimates files, against the truth when there is one.

Fig. 3: norm of the VVS error; Fig. 4: base position (x, y, z in F_c); Fig. 5: base orientation (roll,
pitch, yaw of F_o in F_c); Fig. 6: the first joint (the commanded one: with the truth's ``command``
column, the command is drawn too); Fig. 7: the other joints (e.g. the estimated marker distance).
Every estimates file is one series; rows whose status is ``lost`` or ``ambiguous`` are gaps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .io.csv_files import POSE_COLUMNS, EstimatesTable, read_estimates, read_table
from .rotations import matrices_from_quaternions_xyzw, rpy_from_matrix


def rpy_degrees(table: Mapping[str, np.ndarray] | EstimatesTable) -> np.ndarray:
    """(N, 3) roll, pitch, yaw [deg] of the quaternion columns (NaN rows stay NaN), unwrapped."""
    quaternions = np.column_stack([table[c] for c in ("qx", "qy", "qz", "qw")])
    out = np.full((len(quaternions), 3), np.nan)
    finite = np.all(np.isfinite(quaternions), axis=1) & (np.linalg.norm(np.nan_to_num(quaternions), axis=1) > 0)
    for k, R in zip(np.flatnonzero(finite), matrices_from_quaternions_xyzw(quaternions[finite])):
        out[k] = np.degrees(rpy_from_matrix(R))
    return np.unwrap(out, period=360.0, axis=0) if finite.all() else out


def write_figures(
    series: Mapping[str, EstimatesTable],
    out: Path,
    truth: Mapping[str, np.ndarray] | None = None,
) -> list[Path]:
    """Draw Fig. 3-7 for one or more estimate series; returns the PNG files written.

    Args:
        series: label -> estimates table (:func:`vvstrack.io.read_estimates`).
        out: folder for the PNG files.
        truth: table with ``t``, the pose columns and the joints (and optionally ``command``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    styles = ["-", "--", ":", "-."]
    colours = ["tab:blue", "tab:green", "tab:red", "tab:purple"]
    labels = list(series)
    joints = list(series[labels[0]].joint_names)
    written = []

    def plot_series(ax, column: str | None, values_of=None) -> None:  # noqa: ANN001
        for i, label in enumerate(labels):
            table = series[label]
            values = values_of(table) if values_of is not None else table[column]
            ax.plot(table["t"], values, styles[i % 4], color=colours[i % 4], lw=1.2, label=label)

    def finish(fig, name: str, axes) -> None:  # noqa: ANN001
        axes[-1].set_xlabel("time [s]")
        axes[0].legend(loc="best", fontsize=8)
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # Fig. 3: VVS error norm (error_px is the RMS over the markers: ||e|| = error_px sqrt(n))
    fig, ax = plt.subplots(figsize=(7, 3))
    for i, label in enumerate(labels):
        table = series[label]
        if np.isfinite(table["error_px"]).any():
            norm = table["error_px"] * np.sqrt(table["n_markers"])
            ax.semilogy(table["t"], norm, styles[i % 4], color=colours[i % 4], lw=1.2, label=label)
    ax.set_ylabel("||e|| [px]")
    ax.set_title("Fig. 3: norm of the VVS error")
    finish(fig, "fig3_error.png", [ax])

    # Fig. 4: position
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, column in zip(axes, "xyz"):
        plot_series(ax, column)
        if truth is not None:
            ax.plot(truth["t"], truth[column], "k", lw=0.8, alpha=0.7, label="truth")
        ax.set_ylabel(f"{column} [m]")
    axes[0].set_title("Fig. 4: position of F_o in the camera frame")
    finish(fig, "fig4_position.png", list(axes))

    # Fig. 5: orientation
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    angles = {label: rpy_degrees(table) for label, table in series.items()}
    truth_angles = rpy_degrees(truth) if truth is not None else None
    for k, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
        for i, label in enumerate(labels):
            ax.plot(series[label]["t"], angles[label][:, k], styles[i % 4], color=colours[i % 4], lw=1.2, label=label)
        if truth_angles is not None:
            ax.plot(truth["t"], truth_angles[:, k], "k", lw=0.8, alpha=0.7, label="truth")  # type: ignore[index]
        ax.set_ylabel(f"{name} [deg]")
    axes[0].set_title("Fig. 5: orientation of F_o in the camera frame")
    finish(fig, "fig5_orientation.png", list(axes))

    # Fig. 6: the commanded joint; Fig. 7: the others
    for figure, names, title in (
        ("fig6_joint.png", joints[:1], "Fig. 6: drawer joint"),
        ("fig7_other_joints.png", joints[1:], "Fig. 7: other joints (estimated distances)"),
    ):
        if not names:
            continue
        fig, axes = plt.subplots(len(names), 1, figsize=(7, 2.6 * len(names) + 0.6), sharex=True, squeeze=False)
        axes = list(axes[:, 0])
        for ax, name in zip(axes, names):
            plot_series(ax, name)
            if truth is not None and name in truth:
                ax.plot(truth["t"], truth[name], "k", lw=0.8, alpha=0.7, label="truth")
            if truth is not None and "command" in truth and name == joints[0]:
                ax.plot(truth["t"], truth["command"], "k-.", lw=1.0, label="command")
            ax.set_ylabel(f"{name} [m or rad]")
        axes[0].set_title(title)
        finish(fig, figure, axes)
    return written


def report(estimates: Sequence[Path], out: Path, truth: Path | None = None) -> list[Path]:
    """Figures from estimates files (one series each, labelled by file name), with an optional truth."""
    series = {Path(path).stem: read_estimates(path) for path in estimates}
    truth_table = None
    if truth is not None:
        truth_table = read_table(truth, ["t", *POSE_COLUMNS])
    return write_figures(series, out, truth_table)
