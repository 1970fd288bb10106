"""One default GBIRL fit of a real episode's calibration part, as a whole process: prints JSON
with its CPU and wall seconds and a digest of everything the fit returned (metrics, delay
table, controller bytes), so that paired runs of two checkouts show both the time and whether
the results are identical.

    python bench/fit_time.py --data ring_road_tucson.csv --episode 1 [--seconds 300]

(PYTHONPATH picks the checkout; time two of them side by side, alternated, and compare the
ratio, because the machine's load moves single figures.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a CSV in the shared real-data format")
    ap.add_argument("--episode", type=int, default=0, help="which episode (0-based)")
    ap.add_argument("--seconds", type=float, default=None, help="only this much of the part")
    args = ap.parse_args()
    started = time.perf_counter(), time.process_time()
    # imported here so the figures include the library's import, as a CLI fit's do
    from service.bench.realdata import load_episodes
    from service.irl import fit
    from service.irl.population import first_seconds

    part = [load_episodes(args.data)[args.episode].split(0.7)[0]]
    if args.seconds is not None:
        part = first_seconds(part, args.seconds)
    res = fit("gbirl", part, {"seed": 0})
    metrics = {k: v for k, v in res.metrics.items() if k != "seconds"}  # the fit's own timing
    digest = hashlib.sha256(
        json.dumps(
            {"metrics": metrics, "delay_table": res.history.get("reaction_delay")},
            sort_keys=True,
            default=str,
        ).encode()
        + res.controller.to_bytes()
    ).hexdigest()
    print(
        json.dumps(
            {
                "episode": args.episode,
                "samples": int(sum(len(e) for e in part)),
                "cpu_s": round(time.process_time() - started[1], 3),
                "wall_s": round(time.perf_counter() - started[0], 3),
                "controller_kind": res.controller.kind,
                "digest": digest[:16],
            }
        )
    )


if __name__ == "__main__":
    main()
