"""Adam on one parameter tensor, step for step the arithmetic of ``torch.optim.Adam``.

Constructing a ``torch.optim`` optimizer imports ``torch._dynamo`` on its first use in a
process, which took 6-8 s here: more than a whole fit of a short demonstration. The outer loop
needs Adam's update on one small tensor only, so it is written out with the same tensor
operations in the same order (torch's single-tensor CPU path at its defaults: no weight decay,
no amsgrad), and ``tests/unit/irl/test_adam.py`` checks it against ``torch.optim.Adam`` bit
for bit.
"""

from __future__ import annotations

import torch


class Adam:
    """Adam on ``param`` (updated in place); ``step(grad)`` is one update."""

    def __init__(
        self,
        param: torch.Tensor,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.param, self.lr, self.betas, self.eps = param, float(lr), betas, float(eps)
        self.exp_avg = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.exp_avg_sq = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.steps = 0

    def step(self, grad: torch.Tensor) -> None:
        beta1, beta2 = self.betas
        self.steps += 1
        with torch.no_grad():
            self.exp_avg.lerp_(grad, 1 - beta1)
            self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            # torch counts steps in a float32 tensor and reads them back as a Python float
            step = float(self.steps)
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = self.lr / bias_correction1
            denom = (self.exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
            self.param.addcdiv_(self.exp_avg, denom, value=-step_size)
