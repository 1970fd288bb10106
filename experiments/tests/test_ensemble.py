"""The ensemble experiment: a bag leaves one block out and keeps the order inside the rest, and
the averaged controller is the benchmark's loop for one member."""

import numpy as np

from experiments.ensemble import BAGS, ensemble_rmspe
from service.bench.population import _held_out
from service.irl.config import GBIRLConfig
from service.irl.episode import without_block
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import NAMES, parameter_rows

CALM = {"v0": 30.0, "T": 1.8, "s0": 2.5, "a": 1.0, "b": 1.5}
SPORTY = {"v0": 35.0, "T": 0.9, "s0": 1.5, "a": 2.0, "b": 3.0}


def test_a_bag_leaves_out_one_contiguous_block_and_keeps_the_rest_in_order(episode):
    for j in range(BAGS):
        pieces = without_block([episode], j, BAGS)
        lo, hi = (j * len(episode)) // BAGS, ((j + 1) * len(episode)) // BAGS
        kept = np.concatenate([p.t for p in pieces])
        np.testing.assert_array_equal(kept, np.concatenate([episode.t[:lo], episode.t[hi:]]))
        assert all(p.driver == episode.driver for p in pieces)
    # the first and last blocks leave one piece, the others two
    assert [len(without_block([episode], j, BAGS)) for j in range(BAGS)] == [1, 2, 2, 2, 1]


def test_one_member_is_the_benchmarks_loop_and_copies_change_nothing(episode):
    intent = intent_idm_config(GBIRLConfig())
    row = parameter_rows([CALM])[0]
    alone = _held_out(row, episode, intent)
    assert ensemble_rmspe(row[None], episode, intent) == alone
    assert ensemble_rmspe(np.vstack([row, row, row]), episode, intent) == alone


def test_two_different_members_drive_neither_ones_way(episode):
    intent = intent_idm_config(GBIRLConfig())
    rows = parameter_rows([CALM, SPORTY])
    each = [ensemble_rmspe(r[None], episode, intent) for r in rows]
    both = ensemble_rmspe(rows, episode, intent)
    assert both not in each
    assert list(NAMES) == list(CALM)
