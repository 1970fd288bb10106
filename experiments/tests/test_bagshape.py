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


def test_the_pull_keeps_what_the_bag_agrees_on_and_moves_what_it_does_not():
    from experiments.bag_shrinkage import shrunk

    centre = np.log([30.0, 1.5, 2.0, 1.0, 1.5])
    tau = np.full(5, 0.5)
    members = np.array([[20.0, 1.0, 3.0, 2.0, b] for b in (1.0, 2.0, 4.0, 0.5, 3.0)])
    mean = np.exp(np.log(members).mean(0))
    np.testing.assert_allclose(shrunk(members, centre, tau, 0.0), mean)
    pulled = shrunk(members, centre, tau, 4.0)
    # the four parameters every bag agrees on keep the bag's value; b, spread, moves to the centre
    np.testing.assert_allclose(pulled[:4], mean[:4])
    assert abs(np.log(pulled[4]) - centre[4]) < abs(np.log(mean[4]) - centre[4])
    np.testing.assert_allclose(shrunk(members, centre, tau, 1e12)[4], np.exp(centre[4]), rtol=1e-6)
