"""The bag-shape experiment: a bag without several blocks keeps every run of the others in
order, and one block left out is the shipped bag exactly."""

import numpy as np

from experiments.bagshape import bags_of, without_blocks
from service.irl.episode import without_block


def test_one_block_left_out_is_the_shipped_bag(episode):
    for j in range(5):
        mine = without_blocks([episode], [j], 5)
        shipped = without_block([episode], j, 5)
        assert [len(p) for p in mine] == [len(p) for p in shipped]
        for a, b in zip(mine, shipped, strict=True):
            np.testing.assert_array_equal(a.t, b.t)


def test_two_blocks_left_out_keep_the_rest_in_order(episode):
    n = len(episode)
    cut = [(j * n) // 5 for j in range(6)]
    pieces = without_blocks([episode], [1, 3], 5)
    kept = np.concatenate([p.t for p in pieces])
    expected = np.concatenate(
        [episode.t[cut[0] : cut[1]], episode.t[cut[2] : cut[3]], episode.t[cut[4] : cut[5]]]
    )
    np.testing.assert_array_equal(kept, expected)
    assert len(pieces) == 3
    # adjacent blocks left out leave one gap, not two
    assert len(without_blocks([episode], [1, 2], 5)) == 2


def test_a_shape_has_one_bag_per_combination(episode):
    assert len(bags_of([episode], 5, 2)) == 10
    assert len(bags_of([episode], 3, 1)) == 3
    each = [sum(len(p) for p in bag) for bag in bags_of([episode], 5, 2)]
    assert all(abs(k - 0.6 * len(episode)) <= 3 for k in each)
