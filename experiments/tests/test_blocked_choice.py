"""The blocked choice: each bag member is scored on exactly the block it left out."""

import numpy as np

from experiments.blocked_choice import choose, left_out_block
from service.irl.episode import without_block


def test_the_left_out_block_is_what_the_bag_does_not_see(episode):
    for j in range(5):
        seen = np.concatenate([p.t for p in without_block([episode], j, 5, min_piece_s=0.0)])
        (block,) = left_out_block([episode], j, 5)
        assert not np.intersect1d(seen, block.t).size
        np.testing.assert_array_equal(np.sort(np.concatenate([seen, block.t])), episode.t)


def test_the_prior_is_left_only_for_a_lower_blocked_error_beyond_the_margin():
    assert choose({"prior": 0.2, "none": 0.19}, 0.0) == "none"
    assert choose({"prior": 0.2, "none": 0.19}, 0.1) == "prior"
    assert choose({"prior": 0.2, "none": 0.17}, 0.1) == "none"
    assert choose({"prior": 0.2, "none": 0.2}, 0.0) == "prior"  # a tie keeps the prior
    assert choose({"prior": float("nan"), "none": 0.1}, 0.0) == "prior"
