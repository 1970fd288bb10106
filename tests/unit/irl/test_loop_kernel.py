"""The compiled closed loop against the numpy loop it replaced, bit for bit.

``numpy_aligned_runs`` below is the numpy loop of ``service.irl.idm._aligned_runs`` as it was
before the loop was compiled (session 23), kept here as the reference: the compiled loop, and
the numpy loop small loops still run, must give every lane's spacing error to the last bit,
NaN candidates, delays, runs that end early and per-run steps included.
"""

from collections.abc import Sequence

import numpy as np
import pytest

from service.irl import idm
from service.irl.episode import Episode, LeaderMotion, leader_step_speeds
from service.irl.idm import NAMES, _aligned_runs, _Run, idm_accel

from .conftest import make_episode


def numpy_aligned_runs(
    p: np.ndarray,
    blocks: Sequence[tuple[_Run, int]],
    max_accel: float,
    max_decel: float,
    leader_motion: LeaderMotion,
) -> list[np.ndarray]:
    """Spacing RMSPE of every lane (row i of ``p``), block by block: ``blocks`` gives each
    consecutive block's run and its number of lanes, shortest run first. Every run is stepped
    from its own start at step 0 of the loop: the step of
    :func:`~service.irl.episode.simulate`, its lanes reset to the observed state at its start
    and, like :class:`~service.irl.episode.ObservationDelay`, perceiving that state until their
    delay has passed."""
    runs = [run for run, _ in blocks]
    sizes = [size for _, size in blocks]
    lengths = [run.end - run.start for run in runs]
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    lanes, steps = int(edges[-1]), max(lengths)
    # per run, the leader over its steps (held after its end, where no output is scored)
    vl = np.empty((steps, len(runs)))
    vl_step = np.empty((steps, len(runs)))
    for j, (run, n) in enumerate(zip(runs, lengths, strict=True)):
        full = np.asarray(run.episode.leader_speed, float)
        vl[:n, j], vl[n:, j] = full[run.start : run.end], full[run.end - 1]
        ahead = leader_step_speeds(full, leader_motion)[run.start : run.end]
        vl_step[:n, j], vl_step[n:, j] = ahead, ahead[-1]
    dts = {run.episode.dt for run in runs}
    dt: float | np.ndarray = (
        dts.pop() if len(dts) == 1 else np.repeat([run.episode.dt for run in runs], sizes)
    )
    block = np.repeat(np.arange(len(runs)), sizes)
    late = np.repeat([run.delay for run in runs], sizes)
    par = {k: p[:, i] for i, k in enumerate(NAMES)}
    par["two_sqrt_ab"] = 2 * np.sqrt(par["a"] * par["b"])  # per lane, not per step
    s = np.repeat([run.episode.gap[run.start] for run in runs], sizes).astype(float)
    v = np.repeat([run.episode.speed[run.start] for run in runs], sizes).astype(float)
    # step-major, so that a step's states are written in one contiguous row
    out_s = np.empty((steps, lanes))
    out_v = np.empty((steps, lanes)) if late.any() else None
    flat_s, flat_v = out_s.reshape(-1), (out_s if out_v is None else out_v).reshape(-1)
    lane = np.arange(lanes)
    one_run = len(runs) == 1
    # Only lanes lo.. are stepped: lo grows as the leading (shortest) runs end.
    ends = set(lengths)
    ended = lo = 0
    active, lane_dt = par, dt
    late_a, lane_a, block_a = late, lane, block
    with np.errstate(all="ignore"):
        for k in range(steps):
            if k in ends:
                while lengths[ended] <= k:
                    ended += 1
                new_lo = int(edges[ended])
                s, v = s[new_lo - lo :], v[new_lo - lo :]
                lo = new_lo
                active = {key: x[lo:] for key, x in par.items()}
                late_a, lane_a, block_a = late[lo:], lane[lo:], block[lo:]
                lane_dt = dt if isinstance(dt, float) else dt[lo:]
            lead = vl_step[k, 0] if one_run else vl_step[k].take(block_a)
            out_s[k, lo:] = s
            if out_v is None:
                seen_vl = vl[k, 0] if one_run else vl[k].take(block_a)
                acc = idm_accel(s, v, seen_vl, active, max_decel)
            else:
                out_v[k, lo:] = v
                seen = np.maximum(k - late_a, 0)
                at = seen * lanes + lane_a
                seen_vl = vl.reshape(-1).take(seen * len(runs) + block_a)
                acc = idm_accel(flat_s.take(at), flat_v.take(at), seen_vl, active, max_decel)
            # fmax maps a NaN (a candidate that broke down) to full braking without a pass of
            # its own, as the scoring loop does
            acc = np.minimum(np.fmax(acc, -max_decel), max_accel)
            vn = np.maximum(0.0, v + acc * lane_dt)
            s = s + (lead - 0.5 * (v + vn)) * lane_dt
            v = vn
    out = []
    for run, n, a, b in zip(runs, lengths, edges[:-1], edges[1:], strict=True):
        # each lane's run contiguous again, so that its sum is a loop of its own's
        sim = np.ascontiguousarray(out_s[:n, a:b].T)
        obs = run.episode.gap[run.start : run.end]
        out.append(np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum()))
    return out


def _blocks(episodes: Sequence[Episode], spec) -> list[tuple[_Run, int]]:
    """Runs (episode index, start, length, delay) with their lane counts, shortest first."""
    runs = [
        (_Run(episodes[e], start, start + length, delay), lanes)
        for e, start, length, delay, lanes in spec
    ]
    return sorted(runs, key=lambda r: r[0].end - r[0].start)


def _candidates(lanes: int, seed: int, broken: bool = True) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([5.0, 0.3, 0.5, 0.2, 0.3])
    hi = np.array([45.0, 3.0, 6.0, 4.0, 5.0])
    p = lo + (hi - lo) * rng.random((lanes, len(NAMES)))
    if broken:  # candidates that break down: a NaN, a zero comfortable deceleration, a huge a
        p[0, 3] = np.nan
        p[1, 4] = 0.0
        p[2, 3] = 1e6
    return p


SPECS = {
    "one run": [(0, 0, 300, 0, 40)],
    "runs of several lengths": [(0, 0, 300, 0, 12), (0, 50, 120, 0, 9), (1, 10, 200, 0, 7)],
    "delays": [(0, 0, 300, 3, 10), (1, 0, 250, 0, 6), (0, 100, 90, 7, 5)],
    "a delay longer than a run": [(0, 0, 5, 9, 4), (1, 0, 200, 2, 6)],
}


@pytest.fixture(params=["compiled", "numpy"])
def loop(request, monkeypatch):
    """Every loop run compiled, or every loop in numpy (the small loops' path)."""
    monkeypatch.setattr(idm, "COMPILED_LOOP_CELLS", 0 if request.param == "compiled" else 1 << 62)
    return request.param


@pytest.mark.parametrize("motion", ["ballistic", "held"])
@pytest.mark.parametrize("name", list(SPECS))
def test_the_loop_is_the_numpy_loop_before_it_bit_for_bit(loop, name: str, motion: LeaderMotion):
    episodes = [make_episode(seconds=40.0, seed=3), make_episode(seconds=30.0, seed=4)]
    blocks = _blocks(episodes, SPECS[name])
    p = _candidates(sum(n for _, n in blocks), seed=len(name))
    got = _aligned_runs(p, blocks, 3.0, 9.0, motion)
    want = numpy_aligned_runs(p, blocks, 3.0, 9.0, motion)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_small_loops_stay_in_numpy_and_large_ones_are_compiled():
    assert idm.closed_loop_lanes_of(idm.COMPILED_LOOP_CELLS - 1) is idm.numpy_lanes
    assert idm.closed_loop_lanes_of(idm.COMPILED_LOOP_CELLS) is idm._compiled_or_numpy


def _loop_inputs(delayed: bool) -> dict:
    """A loop's inputs as _aligned_runs makes them: two runs of the same length and a longer
    one, stop-and-go leaders that halt (speeds of exactly zero), candidates that break down."""
    rng = np.random.default_rng(11)
    steps, sizes, lengths = 400, (6, 5, 9), (250, 250, 400)
    lanes, runs = sum(sizes), len(sizes)
    p = _candidates(lanes, seed=12)
    vl = np.maximum(0.0, 8.0 + rng.standard_normal((steps, runs)).cumsum(0) * 0.4)
    edges = np.concatenate([[0], np.cumsum(sizes)])
    ended_at = np.searchsorted(np.asarray(lengths), np.arange(steps), side="right")
    late = rng.integers(0, 8, lanes) if delayed else np.zeros(lanes, np.int64)
    return {
        "out_s": np.empty((steps, lanes)),
        "out_v": np.empty((steps, lanes)) if delayed else np.empty((0, lanes)),
        "s_start": rng.uniform(2.0, 30.0, lanes),
        "v_start": np.where(rng.random(lanes) < 0.3, 0.0, rng.uniform(0.0, 12.0, lanes)),
        **{k: np.ascontiguousarray(p[:, i]) for i, k in enumerate(NAMES)},
        "two_sqrt_ab": 2 * np.sqrt(p[:, 3] * p[:, 4]),
        "vl": vl,
        "vl_step": 0.5 * (vl + np.concatenate([vl[1:], vl[-1:]])),
        "block": np.repeat(np.arange(runs), sizes).astype(np.int64),
        "late": late.astype(np.int64),
        "dt": np.full(lanes, 0.1),
        "first_lane": edges[ended_at].astype(np.int64),
        "max_accel": 3.0,
        "max_decel": 9.0,
    }


@pytest.mark.parametrize("delayed", [False, True])
def test_the_kernels_trajectories_are_numpys_to_the_sign_of_zero(delayed: bool):
    from service.irl.loop_kernel import closed_loop_lanes

    compiled, numpy = _loop_inputs(delayed), _loop_inputs(delayed)
    closed_loop_lanes(*compiled.values())
    idm.numpy_lanes(*numpy.values())
    lengths = np.repeat((250, 250, 400), (6, 5, 9))
    for key in ("out_s", "out_v") if delayed else ("out_s",):
        for lane, n in enumerate(lengths):  # rows after a run's end are never written
            got, want = compiled[key][:n, lane], numpy[key][:n, lane]
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


def test_a_failing_compiled_loop_falls_back_to_numpys(monkeypatch, caplog):
    import service.irl.loop_kernel as kernel

    def broken(*args):
        args[0][:] = np.nan  # a failed attempt's half-written output
        raise EOFError("a damaged cache file")

    monkeypatch.setattr(kernel, "closed_loop_lanes", broken)
    monkeypatch.setattr(idm, "COMPILED_LOOP_CELLS", 0)
    monkeypatch.setattr(idm, "_compiled_failed", [])
    episodes = [make_episode(seconds=40.0, seed=3), make_episode(seconds=30.0, seed=4)]
    blocks = _blocks(episodes, SPECS["delays"])
    p = _candidates(sum(n for _, n in blocks), seed=1)
    with caplog.at_level("WARNING", logger="service.irl.idm"):
        got = _aligned_runs(p, blocks, 3.0, 9.0, "ballistic")
    want = numpy_aligned_runs(p, blocks, 3.0, 9.0, "ballistic")
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    assert "numpy's loop serves instead" in caplog.text
    assert idm.closed_loop_lanes_of(1 << 40) is idm.numpy_lanes  # not tried again


def test_runs_with_different_steps_are_each_the_numpy_loop(loop):
    slow = make_episode(seconds=40.0, seed=5)
    fine = make_episode(seconds=80.0, seed=6)
    coarse = Episode.from_columns(  # every other sample: a step of 0.2 s
        {k: getattr(fine, k)[::2] for k in ("t", "speed", "gap", "leader_speed")}
    )
    assert coarse.dt == pytest.approx(0.2)
    blocks = _blocks([slow, coarse], [(0, 0, 300, 2, 8), (1, 0, 150, 1, 8)])
    p = _candidates(16, seed=9)
    got = _aligned_runs(p, blocks, 2.5, 8.0, "ballistic")
    want = numpy_aligned_runs(p, blocks, 2.5, 8.0, "ballistic")
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
