"""The recency experiment: what each candidate's calibrations see."""

import numpy as np

from experiments.recency import last_fraction, last_seconds, members_of
from service.irl.config import GBIRLConfig
from service.irl.gbirl.problem import intent_bags


def test_the_last_part_is_the_end_of_the_episode(episode):
    (half,) = last_fraction([episode], 0.5)
    np.testing.assert_array_equal(half.t, episode.t[len(episode) - len(half) :])
    assert abs(len(half) - len(episode) / 2) <= 1
    (end,) = last_seconds([episode], 20.0)
    assert len(end) == round(20.0 / episode.dt)
    assert end.t[-1] == episode.t[-1]
    (whole,) = last_seconds([episode], 1e6)  # longer than the episode: all of it
    assert len(whole) == len(episode)


def test_a_weighting_candidate_bags_the_part_and_weighs_each_bag(episode):
    cfg = GBIRLConfig()
    part = [episode]
    seconds = len(episode) * episode.dt
    lo, hi = cfg.reward.intent_bag_seconds
    assert lo <= seconds <= hi, "the fixture is inside the bagging window"
    plain = members_of(part, "all", cfg)
    twice = members_of(part, "recent2x", cfg)
    assert len(plain) == len(twice) == cfg.reward.intent_bags
    assert [len(p) for p in plain[0]] == [
        len(p) for p in intent_bags(part, cfg.reward.intent_bags)[0]
    ]
    for bag, weighted in zip(plain, twice, strict=True):
        kept = sum(len(p) for p in bag)
        # every sample once, the bag's pieces' last halves once more
        assert kept < sum(len(p) for p in weighted) <= kept + kept // 2 + len(bag)


def test_a_truncating_candidate_is_bagged_by_what_it_keeps(episode):
    cfg = GBIRLConfig()
    cfg = cfg.model_copy(
        update={"reward": cfg.reward.model_copy(update={"intent_bag_seconds": (50.0, 120.0)})}
    )
    assert len(members_of([episode], "all", cfg)) == cfg.reward.intent_bags  # 80 s: bagged
    (alone,) = members_of([episode], "last_half", cfg)  # its 40 s: below the window
    assert [len(p) for p in alone] == [len(last_fraction([episode], 0.5)[0])]
