"""UniformAdam: Adam with one step size per tensor, for surfaces optimised vertex by vertex.

Adam divides each entry's step by that entry's own gradient RMS, so every vertex moves by about
the learning rate whatever the size of its gradient, and the noisy part of an SDS gradient gets
carved into the surface vertex by vertex. UniformAdam ("Large Steps in Inverse Rendering of
Geometry", Nicolet et al. 2021, §5) divides by the largest per-entry RMS of the tensor instead:
the step keeps the gradient's own shape, so entries with small (noise-level) gradients make small
moves. Pair it with a smoothed gradient (geometry.tetgrid.smooth_on_edges).
"""

from __future__ import annotations

import torch


class UniformAdam(torch.optim.Optimizer):
    """Adam whose denominator is one number per parameter tensor: the max over its entries of √v̂.

    A parameter group with ``uniform=False`` gets plain Adam (per-entry denominators), so one
    optimizer (and one checkpoint entry) can serve a surface and its colours.
    """

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8, uniform: bool = True):
        if lr <= 0:
            raise ValueError(f"lr must be positive, got {lr}")
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps, uniform=uniform))

    @torch.no_grad()
    def step(self, closure=None):
        for group in self.param_groups:
            b1, b2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["step"] = torch.zeros(())
                    state["exp_avg"] = torch.zeros_like(p)
                    state["exp_avg_sq"] = torch.zeros_like(p)
                state["step"] += 1
                t = float(state["step"])
                state["exp_avg"].mul_(b1).add_(p.grad, alpha=1 - b1)
                state["exp_avg_sq"].mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
                m_hat = state["exp_avg"] / (1 - b1**t)
                v_hat = state["exp_avg_sq"] / (1 - b2**t)
                denom = (v_hat.max() if group["uniform"] else v_hat).sqrt() + group["eps"]
                p.sub_(m_hat / denom, alpha=group["lr"])
        return None
