"""Write ``examples/cars.csv``: a tiny multi-driver car-following file for the quick start.

Two synthetic drivers (a calm and a close follower) behind the same stop-and-go leader,
two 15 s episodes each at 10 Hz, simulated with the Intelligent Driver Model in numpy.
Deterministic (fixed seeds): running it again writes the same bytes.

    python examples/make_cars.py            # rewrites examples/cars.csv
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

DT = 0.1
SECONDS = 15.0
# IDM parameters per driver: desired time headway T [s], minimum gap s0 [m],
# maximum acceleration a and comfortable deceleration b [m/s²], desired speed v0 [m/s].
DRIVERS = {
    "calm": {"T": 1.8, "s0": 3.0, "a": 0.8, "b": 1.5, "v0": 28.0},
    "close": {"T": 0.9, "s0": 1.5, "a": 1.6, "b": 2.5, "v0": 33.0},
}


def leader(n: int, seed: int) -> np.ndarray:
    """A leader that slows down and speeds up again (period 20 s), with a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    return np.clip(12.0 + 5.0 * np.sin(2 * np.pi * t / 20.0) + rng.normal(0, 0.05, n), 0, None)


def follow(
    vl: np.ndarray, T: float, s0: float, a: float, b: float, v0: float
) -> tuple[np.ndarray, np.ndarray]:
    n = len(vl)
    v, s = np.empty(n), np.empty(n)
    v[0], s[0] = vl[0], s0 + T * vl[0]
    for k in range(n - 1):
        s_star = s0 + max(0.0, v[k] * T + v[k] * (v[k] - vl[k]) / (2 * np.sqrt(a * b)))
        acc = float(np.clip(a * (1 - (v[k] / v0) ** 4 - (s_star / max(s[k], 0.1)) ** 2), -9, a))
        v[k + 1] = max(0.0, v[k] + acc * DT)
        s[k + 1] = s[k] + (vl[k] - 0.5 * (v[k] + v[k + 1])) * DT
    return v, s


def main(path: Path = Path(__file__).with_name("cars.csv")) -> None:
    n = int(round(SECONDS / DT))
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["driver_id", "episode_id", "t", "speed", "gap", "leader_speed"])
        for episode in (1, 2):
            vl = leader(n, seed=episode)
            for name, params in DRIVERS.items():
                v, s = follow(vl, **params)
                for k in range(n):
                    writer.writerow(
                        [
                            name,
                            f"{name}-{episode}",
                            f"{k * DT:.1f}",
                            f"{v[k]:.3f}",
                            f"{s[k]:.3f}",
                            f"{vl[k]:.3f}",
                        ]
                    )
    print(f"wrote {path} ({4 * n} rows)")


if __name__ == "__main__":
    main()
