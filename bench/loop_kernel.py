"""The compiled IDM loop's time per lane-step on made-up lanes, against numpy's loop and,
optionally, another checkout's kernel: one JSON row per loop shape, after a warm-up call,
the fastest of three calls. Every row also says whether the trajectories are identical.

    python bench/loop_kernel.py [--against OTHER/service/irl/loop_kernel.py]

(give the other checkout its own numba cache: NUMBA_CACHE_DIR=$(mktemp -d) python ...)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from types import ModuleType
from typing import Any

import numpy as np

from service.irl import loop_kernel
from service.irl.idm import numpy_lanes

SHAPES = ((200, 3000, 1), (3000, 600, 15), (6000, 600, 30), (20000, 600, 100))  # lanes, steps, runs


def loop_inputs(lanes: int, steps: int, runs: int, delayed: bool, seed: int = 0) -> dict[str, Any]:
    """A loop's arguments: ``runs`` runs of equal lanes, each with its own delay (0-7 steps)."""
    rng = np.random.default_rng(seed)
    sizes = np.full(runs, lanes // runs)
    late = rng.integers(0, 8, runs) if delayed else np.zeros(runs, np.int64)
    p = rng.uniform([20, 0.5, 1, 0.5, 0.5], [40, 2, 4, 3, 3], (lanes, 5))
    vl = np.maximum(0.0, 12 + rng.standard_normal((steps, runs)).cumsum(0) * 0.3)
    return {
        "out_s": np.empty((steps, lanes)),
        "out_v": np.empty((steps if delayed else 0, lanes)),
        "s_start": rng.uniform(5, 30, lanes),
        "v_start": rng.uniform(0, 15, lanes),
        **{k: np.ascontiguousarray(p[:, i]) for i, k in enumerate(("v0", "T", "s0", "a", "b"))},
        "two_sqrt_ab": 2 * np.sqrt(p[:, 3] * p[:, 4]),
        "vl": vl,
        "vl_step": vl.copy(),
        "block": np.repeat(np.arange(runs), sizes).astype(np.int64),
        "late": np.repeat(late, sizes).astype(np.int64),
        "dt": np.full(lanes, 0.1),
        "first_lane": np.zeros(steps, np.int64),
        "max_accel": 4.0,
        "max_decel": 9.0,
    }


def ns_per_lane_step(loop: Any, inputs: dict[str, Any]) -> tuple[float, np.ndarray]:
    args = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in inputs.items()}
    loop(*args.values())  # warm-up: numba's compilation or cache
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        loop(*args.values())
        best = min(best, time.perf_counter() - t)
    steps, lanes = inputs["out_s"].shape
    return round(best / lanes / steps * 1e9, 2), args["out_s"]


def other_kernel(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("other_loop_kernel", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", help="another checkout's service/irl/loop_kernel.py")
    args = parser.parse_args()
    loops = {"kernel": loop_kernel.closed_loop_lanes, "numpy": numpy_lanes}
    if args.against:
        loops["other"] = other_kernel(args.against).closed_loop_lanes
    for lanes, steps, runs in SHAPES:
        for delayed in (False, True):
            inputs = loop_inputs(lanes, steps, runs, delayed)
            row: dict[str, Any] = {"lanes": lanes, "steps": steps, "runs": runs, "delayed": delayed}
            outs = {}
            for name, loop in loops.items():
                row[f"{name}_ns"], outs[name] = ns_per_lane_step(loop, inputs)
            if "other" in loops:
                row["kernel_over_other"] = round(row["kernel_ns"] / row["other_ns"], 3)
            row["identical"] = all(np.array_equal(outs["kernel"], o) for o in outs.values())
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
