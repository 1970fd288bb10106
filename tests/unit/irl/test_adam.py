"""The outer loop's Adam against torch.optim.Adam, bit for bit."""

from __future__ import annotations

import subprocess
import sys

import torch

from service.irl.gbirl.adam import Adam


def test_adam_equals_torch_optim_bit_for_bit() -> None:
    gen = torch.Generator().manual_seed(3)
    start = torch.randn(7, dtype=torch.float64, generator=gen)
    ours = start.clone()
    theirs = start.clone().requires_grad_(True)
    mine = Adam(ours, lr=0.05)
    ref = torch.optim.Adam([theirs], lr=0.05)
    for _ in range(25):
        # gradients of every scale, signs and a zero, as an outer loop meets them
        g = torch.randn(7, dtype=torch.float64, generator=gen) * 10.0 ** torch.randint(
            -6, 4, (7,), generator=gen
        )
        g[3] = 0.0
        mine.step(g)
        ref.zero_grad()
        theirs.grad = g.clone()
        ref.step()
        assert torch.equal(ours, theirs.detach())
    assert not torch.equal(ours, start)


def test_adam_moves_against_the_gradient() -> None:
    x = torch.zeros(2, dtype=torch.float64)
    Adam(x, lr=0.1).step(torch.tensor([1.0, -2.0], dtype=torch.float64))
    # the first step is lr * sign(g) (the bias-corrected moments cancel)
    assert torch.allclose(x, torch.tensor([-0.1, 0.1], dtype=torch.float64))


def test_a_fit_does_not_import_torch_dynamo() -> None:
    """The reason this Adam exists: torch.optim imports torch._dynamo when an optimizer is
    constructed, several seconds of a process's first fit."""
    code = (
        "import sys, numpy as np\n"
        "from service.irl import Episode, fit\n"
        "t = np.arange(0, 40, 0.1)\n"
        "vl = 10 + 2 * np.sin(t / 5)\n"
        "ep = Episode.from_columns({'t': t, 'speed': vl, 'gap': 15 + 0 * t, 'leader_speed': vl})\n"
        "fit('gbirl', [ep], {'seed': 0, 'restarts': 2, 'refine': 1, 'outer_steps': 1,"
        " 'shrinkage': 'none'})\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
