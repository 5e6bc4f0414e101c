"""Figures like the paper's Figs. 7–10 (matplotlib, Agg backend, PNG).

* :func:`task_space_figure` (Fig. 7): heave [mm], roll and pitch [deg] against time,
  reference and responses.
* :func:`joint_figure` (Figs. 8 and 9): slider positions q1, q6, q8 [m] with their
  references, and the control action [V] of each law.
* :func:`sweep_figure` (Fig. 10): RMS error [mm] against the sine's frequency [Hz] per law,
  with the least-squares lines and their slopes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display, and safe in worker processes
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

from server.control.runtime.runner import RunLog

__all__ = ["error_figure", "joint_figure", "sweep_figure", "task_space_figure"]

_JOINTS = ("q1 (s1)", "q6 (s2)", "q8 (s3)")
_REF_STYLE = {"color": "green", "lw": 1.6, "label": "reference"}


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def task_space_figure(logs: Mapping[str, RunLog], reference: npt.NDArray[np.float64], path: Path, *,
                      title: str) -> Path:
    """Heave, roll and pitch of each run against the task-space reference (Fig. 7)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    scale = (1e3, 180.0 / math.pi, 180.0 / math.pi)
    labels = ("heave [mm]", "roll [deg]", "pitch [deg]")
    t = next(iter(logs.values())).t
    for i, ax in enumerate(axes):
        ax.plot(t, reference[: len(t), i] * scale[i], **_REF_STYLE)
        for log in logs.values():
            ax.plot(log.t, log.pose[:, i] * scale[i], lw=1.0, label=log.controller)
        ax.set_ylabel(labels[i])
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def joint_figure(logs: Mapping[str, RunLog], path: Path, *, title: str) -> Path:
    """Slider positions with references (left) and control volts (right) per joint (Figs. 8, 9)."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    first = next(iter(logs.values()))
    for j in range(3):
        ax_q, ax_v = axes[j]
        ax_q.plot(first.t, first.reference[:, j], **_REF_STYLE)
        for log in logs.values():
            ax_q.plot(log.t, log.sliders[:, j], lw=1.0, label=log.controller)
            ax_v.plot(log.t, log.volts[:, j], lw=0.8, label=log.controller)
        ax_q.set_ylabel(f"{_JOINTS[j]} [m]")
        ax_v.set_ylabel(f"control {_JOINTS[j]} [V]")
        for ax in (ax_q, ax_v):
            ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{title}: joint positions")
    axes[0, 1].set_title(f"{title}: control action")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 1].legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    return _save(fig, path)


def error_figure(logs: Mapping[str, RunLog], path: Path, *, title: str) -> Path:
    """Joint errors e = q − q_d [mm] of every run (log scale of |e| hides signs, so linear)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for j, ax in enumerate(axes):
        for log in logs.values():
            ax.plot(log.t, log.error[:, j] * 1e3, lw=0.8, label=log.controller)
        ax.set_ylabel(f"e {_JOINTS[j]} [mm]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def sweep_figure(frequencies: Sequence[float], rms: Mapping[str, Sequence[float]],
                 slopes: Mapping[str, float], titles: Mapping[str, str], path: Path) -> Path:
    """RMS error against frequency per law, with fitted lines (Fig. 10)."""
    fig, ax = plt.subplots(figsize=(8, 5))
    f = np.asarray(frequencies)
    for name, values in rms.items():
        y = np.asarray(values) * 1e3
        line, = ax.plot(f, y, "o-", label=f"{titles.get(name, name)} (slope {slopes[name] * 1e3:.3g} mm/Hz)")
        fit = np.polyfit(f, y, 1)
        ax.plot(f, np.polyval(fit, f), "--", color=line.get_color(), lw=0.8)
    ax.set_xlabel("frequency of the heave sine [Hz]")
    ax.set_ylabel("RMS joint error [mm]")
    ax.set_title("RMS error of point-to-point and trajectory controllers (Fig. 10)")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)
