"""The figures of an evaluation as PNG bytes (matplotlib, headless).

Figure numbers refer to the thesis: driver vs controllers over time (Figures 23–25),
training loss and θ histories (Figures 21–22), the inner loop's weight history (Figure 20),
and the personalisation matrix.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _png(fig: Any) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def trajectories(
    t: np.ndarray,
    driver: Mapping[str, np.ndarray],
    controllers: Mapping[str, Mapping[str, np.ndarray]],
    *,
    title: str,
) -> bytes:
    """Speed, gap and acceleration against time: the driver and each controller."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for ax, key, label in zip(
        axes,
        ("speed", "gap", "accel"),
        ("speed [m/s]", "gap [m]", "acceleration [m/s²]"),
        strict=True,
    ):
        ax.plot(t, driver[key], color="black", lw=1.8, label="driver")
        if key == "speed" and "leader_speed" in driver:
            ax.plot(t, driver["leader_speed"], color="0.6", lw=1, ls=":", label="leader")
        for name, run in controllers.items():
            ax.plot(t, run[key], lw=1.1, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _png(fig)


def training_history(
    loss: Sequence[float], theta: Sequence[Mapping[str, float]], *, title: str
) -> bytes:
    """Outer-loop loss and θ over the iterations."""
    fig, (ax_loss, ax_theta) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax_loss.plot(np.arange(len(loss)), loss)
    ax_loss.set_yscale("log" if min(loss, default=1) > 0 else "linear")
    ax_loss.set_xlabel("outer iteration")
    ax_loss.set_ylabel("loss")
    ax_loss.grid(alpha=0.3)
    names = sorted({k for step in theta for k in step})
    for name in names:
        ax_theta.plot([step.get(name, np.nan) for step in theta], label=name)
    ax_theta.set_xlabel("outer iteration")
    ax_theta.set_ylabel("θ")
    ax_theta.grid(alpha=0.3)
    if names:
        ax_theta.legend(fontsize=7, ncol=2)
    fig.suptitle(title)
    return _png(fig)


def weight_history(weights: Sequence[Sequence[float]], *, title: str) -> bytes:
    """Every weight of the inner Q-function against the iteration."""
    w = np.asarray(weights, float)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.plot(w)
    ax.set_xlabel("iteration")
    ax.set_ylabel("W")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return _png(fig)


def personalisation_matrix(
    matrix: np.ndarray, controllers: Sequence[str], drivers: Sequence[str], *, metric: str
) -> bytes:
    """Rows: controllers; columns: whose driving they are scored on. Lower is better."""
    m = np.asarray(matrix, float)
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(drivers), 1.2 + 0.7 * len(controllers)))
    image = ax.imshow(m, cmap="viridis_r")
    ax.set_xticks(range(len(drivers)), drivers, rotation=30, ha="right")
    ax.set_yticks(range(len(controllers)), controllers)
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f"{m[i, j]:.3f}", ha="center", va="center", color="white", fontsize=8)
    ax.set_xlabel("scored on the driving of")
    ax.set_ylabel("controller")
    fig.colorbar(image, ax=ax, label=metric)
    ax.set_title("personalisation matrix")
    return _png(fig)
