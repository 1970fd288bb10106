"""The figures of evaluations and runs as PNG bytes (matplotlib, headless).

Evaluations -- figure numbers refer to the thesis: driver vs controllers over time
(Figures 23–25), training loss and θ histories (Figures 21–22), the inner loop's weight history
(Figure 20), and the personalisation matrix.

Runs (``POST /v1/runs``): the time–space diagram of the fleet with the controlled vehicles
highlighted (:func:`run_space_time`) and the speed / time-headway / TTC distributions of
controlled vs SUMO-driven vehicles (:func:`run_distributions`). The data come from the run's
FCD output (:func:`service.sim.fcd.fcd_plot_data`).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402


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


def coldstart_curve(
    lengths: Sequence[float | str], medians: dict[str, Sequence[float]], *, title: str
) -> bytes:
    """Median spacing RMSPE of each algorithm against how much data it was fitted on."""
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    x = np.arange(len(lengths))
    for name, values in medians.items():
        ax.plot(x, values, marker="o", label=name)
    ax.set_xticks(x, [f"{v:g} s" if not isinstance(v, str) else v for v in lengths])
    ax.set_xlabel("data fitted on (first part of each episode's 70 %)")
    ax.set_ylabel("median spacing RMSPE, last 30 %")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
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


# --- runs (POST /v1/runs): the whole fleet from SUMO's FCD output -------------------------

RUN_GROUP_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple")
TTC_PLOT_MIN_S = 0.1
TTC_PLOT_MAX_S = 1000.0  # TTCs above this are counted but not drawn (closing at ~0 m/s: 1e6 s)
HEADWAY_PLOT_MAX_S = 10.0
TTC_CRITICAL_S = 3.0


def _no_data(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what}", ha="center", va="center", transform=ax.transAxes, color="0.4")


def run_space_time(
    t: Sequence[float] | np.ndarray,
    position: Sequence[float] | np.ndarray,
    speed: Sequence[float] | np.ndarray,
    vehicle: Sequence[str],
    controlled: Sequence[bool] | np.ndarray,
    *,
    title: str,
    position_label: str = "position along the route [m]",
    length_m: float | None = None,
    ring: bool = False,
) -> bytes:
    """Time–space diagram of a run: one point per (vehicle, FCD sample), colored by speed.

    ``t``, ``position``, ``speed``, ``vehicle`` and ``controlled`` are parallel, one entry per
    sample (``controlled``: the sample is driven by a controller). Controller-driven samples are
    also drawn as one black line per vehicle, broken where the vehicle wraps around the ring
    (``ring``: positions in ``[0, length_m)``) or disappears for a while. Stop-and-go waves show
    as red (slow) bands running backwards (down the position axis) in time.

    Samples with a non-finite time, position or speed are left out; no samples at all give a
    valid figure saying so. Arrays of different lengths raise :class:`ValueError`.
    """
    t_ = np.asarray(t, float).ravel()
    x_ = np.asarray(position, float).ravel()
    v_ = np.asarray(speed, float).ravel()
    ids = np.asarray(vehicle, dtype=object).ravel()
    ctl = np.asarray(controlled, bool).ravel()
    if not len(t_) == len(x_) == len(v_) == len(ids) == len(ctl):
        raise ValueError(
            "run_space_time: t, position, speed, vehicle and controlled must have one entry per "
            f"sample (got {len(t_)}, {len(x_)}, {len(v_)}, {len(ids)}, {len(ctl)})"
        )
    keep = np.isfinite(t_) & np.isfinite(x_) & np.isfinite(v_)
    t_, x_, v_, ids, ctl = t_[keep], x_[keep], v_[keep], ids[keep], ctl[keep]

    fig, ax = plt.subplots(figsize=(10, 5.2), layout="constrained")
    if t_.size:
        v_max = max(float(np.max(v_)), 1.0)
        points = ax.scatter(
            t_, x_, c=v_, s=1.5, cmap="RdYlGn", vmin=0.0, vmax=v_max, linewidths=0,
            rasterized=True,
        )  # fmt: skip
        fig.colorbar(points, ax=ax, label="speed [m/s]", pad=0.01)
        segments = _controlled_segments(t_, x_, ids, ctl, length_m if ring else None)
        if segments:
            ax.add_collection(LineCollection(segments, colors="black", linewidths=0.8, alpha=0.85))
            ax.plot([], [], color="black", lw=0.8, label="controlled vehicles")
            ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
        ax.set_xlim(float(t_.min()), float(t_.max()) if t_.max() > t_.min() else t_.min() + 1)
    else:
        _no_data(ax, "vehicle positions")
    if ring and length_m:
        ax.set_ylim(0.0, float(length_m))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(position_label)
    ax.set_title(title)
    ax.grid(alpha=0.25)
    return _png(fig)


def _controlled_segments(
    t: np.ndarray, x: np.ndarray, ids: np.ndarray, controlled: np.ndarray, ring_m: float | None
) -> list[np.ndarray]:
    """Polylines (n, 2) of the controlled samples, one vehicle at a time, split at wraps/gaps."""
    if not controlled.any():
        return []
    t, x, ids = t[controlled], x[controlled], ids[controlled]
    steps = np.diff(np.unique(t))
    max_gap = 2.5 * float(np.median(steps)) if steps.size else np.inf
    _, vehicle = np.unique(ids.astype(str), return_inverse=True)
    order = np.lexsort((t, vehicle))  # by vehicle, then time: one sort for all of them
    t, x, vehicle = t[order], x[order], vehicle[order]
    breaks = (np.diff(vehicle) != 0) | (np.diff(t) > max_gap)
    if ring_m:
        breaks |= np.abs(np.diff(x)) > 0.5 * ring_m
    cuts = np.flatnonzero(breaks) + 1
    segments = []
    for part_t, part_x in zip(np.split(t, cuts), np.split(x, cuts), strict=True):
        if part_t.size >= 2:
            segments.append(np.column_stack([part_t, part_x]))
    return segments


def run_distributions(
    groups: Mapping[str, Mapping[str, Sequence[float] | np.ndarray]], *, title: str
) -> bytes:
    """Histograms of speed, time headway and time to collision, one outline per group.

    ``groups``: label (e.g. ``"controlled"``, ``"SUMO-driven"``) -> ``{"speed": [...],
    "time_headway": [...], "ttc": [...]}`` (m/s, s, s; a missing key counts as no samples).
    The y axis is the share of the group's samples per bin, so groups of very different sizes
    compare; each legend entry gives n (all of the group's samples, drawn or not). Headways
    are drawn up to 10 s; TTCs (closing samples only) on a log axis from 0.1 s up to 1000 s,
    with a line at the critical 3 s and the share of TTCs below 3 s in the legend; both end
    at the pooled 99.5th percentile when that is lower (values below a panel's range are
    counted in its first bin, values above it are not drawn). Non-finite values are dropped; empty
    groups or panels give a valid figure saying "no samples".
    """
    panels = (
        ("speed", "speed [m/s]"),
        ("time_headway", "time headway [s]"),
        ("ttc", "time to collision [s] (closing only, log)"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.9), layout="constrained")
    for ax, (key, label) in zip(axes, panels, strict=True):
        data = {}
        for name, values in groups.items():
            arr = np.asarray(values.get(key, ()), float).ravel()
            data[name] = arr[np.isfinite(arr)]
        drawn = [a for a in data.values() if a.size]
        if not drawn:
            _no_data(ax, "samples")
        else:
            bins = _bins(key, np.concatenate(drawn))
            for i, (name, arr) in enumerate(data.items()):
                color = RUN_GROUP_COLORS[i % len(RUN_GROUP_COLORS)]
                legend = f"{name} (n={arr.size})"
                if key == "ttc" and arr.size:
                    legend += f", {100 * float(np.mean(arr < TTC_CRITICAL_S)):.1f}% < 3 s"
                if not arr.size:
                    ax.plot([], [], color=color, label=legend)
                    continue
                arr = np.maximum(arr, bins[0])  # e.g. TTCs under 0.1 s: in the first bin
                ax.hist(
                    arr, bins=bins, weights=np.full(arr.size, 1.0 / arr.size),
                    histtype="step", lw=1.6, color=color, label=legend,
                )  # fmt: skip
            if key == "ttc":
                ax.set_xscale("log")
                if bins[0] <= TTC_CRITICAL_S <= bins[-1]:
                    ax.axvline(TTC_CRITICAL_S, color="0.3", lw=0.8, ls="--")
            ax.set_xlim(bins[0], bins[-1])
            ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel(label)
        ax.set_ylabel("share of samples")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _png(fig)


def _bins(key: str, pooled: np.ndarray) -> np.ndarray:
    """41 bin edges for one panel of :func:`run_distributions` (``pooled``: finite, non-empty)."""
    if key == "ttc":
        low = float(np.clip(pooled.min(), TTC_PLOT_MIN_S, TTC_PLOT_MAX_S / 10))
        high = float(np.clip(np.percentile(pooled, 99.5), low * 10, TTC_PLOT_MAX_S))
        return np.geomspace(low, high, 41)
    if key == "time_headway":
        low, high = 0.0, min(HEADWAY_PLOT_MAX_S, float(np.percentile(pooled, 99.5)))
    else:
        low, high = min(0.0, float(pooled.min())), float(pooled.max())
    return np.linspace(low, high if high > low else low + 1.0, 41)
