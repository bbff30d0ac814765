"""Real-time chunking's guided sampling (Black et al. 2025, arXiv 2506.07339) for the
policies that generate their chunks by flow (ReactVLA) or diffusion (Diffusion Policy).

At each denoising step RTC estimates the clean chunk from the noisy one, measures its
weighted disagreement with the target prefix, and moves the step along the
vector-Jacobian product of the estimate with that error, scaled by the guidance weight
(``reactvla_bench.executors.rtc.guidance_weight``). The reference is
Physical-Intelligence/real-time-chunking-kinetix, ``src/model.py``
``FlowPolicy.realtime_action``, in flow time tau (0 noise, 1 data):

    x1 = x_tau + (1 - tau) v,   g = (dx1/dx_tau)^T [W (Y - x1)],   v' = v + w(tau) g.

ReactVLA's Mean Flow runs the other way (t = 1 noise, 0 data, ``u = noise - data``), so
there tau = 1 - t, x1 = z - t u and u' = u - w g (as LeRobot's RTC, which also runs time
from 1 to 0). Diffusion Policy predicts the noise eps of x_t = a x0 + b eps (a = sqrt(abar),
b = sqrt(1 - abar)); its x_t is the flow sample z = x_t / (a + b) at tau = a / (a + b), and
the same correction of v, carried back to eps (eps = z - tau v at fixed z), reads
eps' = eps - a w g with g taken with respect to x_t.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ...executors.rtc import guidance_weight


def vjp_correction(clean_estimate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
                   x: torch.Tensor, target: torch.Tensor, weights: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The network output at ``x`` and RTC's correction ``(dx1/dx)^T [W (Y - x1)]``.

    ``clean_estimate(x)`` returns (the network's output, the clean estimate x1); both
    are differentiated from ``x`` alone (the conditioning is a constant)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        output, clean = clean_estimate(x)
        error = (target - clean) * weights
        (correction,) = torch.autograd.grad(clean, x, error)
    return output.detach(), correction.detach()


def sample_flow_guided(velocity_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor],
                                             torch.Tensor],
                       noise: torch.Tensor, steps: int, target: torch.Tensor,
                       weights: torch.Tensor, max_guidance: float) -> torch.Tensor:
    """Mean Flow's sampler (``reactvla.imf.sample``, the grid 1 -> 0) with RTC guidance
    towards ``target`` under ``weights`` (both broadcast against ``noise``).

    The clean estimate at t is z - t u(z, 0, t), the jump straight to data that Mean Flow
    learns; on a step that ends at r = 0 that is the step's own evaluation, on an earlier
    one it costs a second evaluation."""
    z = noise
    grid = torch.linspace(1.0, 0.0, steps + 1, device=noise.device)
    ones = torch.ones(noise.shape[0], device=noise.device)
    for t, r in zip(grid[:-1], grid[1:], strict=True):
        def estimate(x, t=t, r=r):
            u = velocity_fn(x, ones * r, ones * t)
            to_data = u if float(r) == 0.0 else velocity_fn(x, ones * 0.0, ones * t)
            return u, x - t * to_data

        u, correction = vjp_correction(estimate, z, target, weights)
        w = guidance_weight(1.0 - float(t), max_guidance)
        z = z - (t - r) * (u - w * correction)
    return z


def eps_guidance(eps_fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor,
                 abar: float, target: torch.Tensor, weights: torch.Tensor,
                 max_guidance: float) -> torch.Tensor:
    """A diffusion model's noise prediction at x_t with RTC's correction (see the module's
    docstring): eps - sqrt(abar) w(tau) g, tau = a / (a + b)."""
    a, b = abar ** 0.5, (1.0 - abar) ** 0.5

    def estimate(x_t):
        eps = eps_fn(x_t)
        return eps, (x_t - b * eps) / a  # x0, unclipped: the clip has no gradient

    eps, correction = vjp_correction(estimate, x, target, weights)
    return eps - a * guidance_weight(a / (a + b), max_guidance) * correction


def guidance_target(normalize: Callable[[str, torch.Tensor], torch.Tensor],
                    prefix: np.ndarray, weights: np.ndarray, horizon: int, offset: int,
                    device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The prefix in the model's (normalised) action space, placed at ``offset`` of a
    (1, horizon, A) target, and its weights as (1, horizon, 1), zero elsewhere; the prefix
    is cut to the horizon."""
    prefix = np.asarray(prefix, np.float32)
    count = max(0, min(len(prefix), horizon - offset))
    target = torch.zeros((1, horizon, prefix.shape[-1]), device=device)
    mask = torch.zeros((1, horizon, 1), device=device)
    if count:
        actions = torch.as_tensor(prefix[:count], device=device)[None]
        target[:, offset:offset + count] = normalize("action", actions)
        mask[0, offset:offset + count, 0] = torch.as_tensor(
            np.asarray(weights, np.float32)[:count], device=device)
    return target, mask
