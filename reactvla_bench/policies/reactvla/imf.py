"""Improved Mean Flow (iMF): the training objective and the few-step sampler.

Mean Flow learns the average velocity ``u(z_t, r, t)`` over the interval [r, t] of the flow
``z_t = (1 - t) x + t e`` from data x (t = 0) to noise e (t = 1), so one evaluation moves a
sample from t to r: ``z_r = z_t - (t - r) u(z_t, r, t)``. The improved objective (the
ReactVLA paper's Algorithm 1; Geng et al., "Improved Mean Flows"; reference:
modeling_imf_attnres.py ``compute_loss``, imeanflow ``imf.py``) regresses the compound
velocity

    V = u + (t - r) * stopgrad(du/dt),   du/dt = JVP of u along (v_theta, 0, 1),

onto the instantaneous target ``v_g = e - x``, where ``v_theta = u(z_t, t, t)`` is the
network's own instantaneous velocity (no gradient). With r = t the loss is plain flow
matching on u.

``velocity_fn(z, r, t)`` is any function of the noisy sample (B, ...) and the two times (B,):
the conditioning is closed over by the caller, so encoders stay outside the JVP.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.func import jvp

VelocityFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def pseudo_huber(error: torch.Tensor, delta: float = 1.0) -> torch.Tensor:
    """Elementwise delta^2 (sqrt(1 + (error / delta)^2) - 1) (Charbonnier; paper, appendix)."""
    return delta**2 * (torch.sqrt(1.0 + (error / delta) ** 2) - 1.0)


def sample_times(batch: int, mu: float, sigma: float, flow_matching_fraction: float,
                 generator: torch.Generator | None = None, device: torch.device | str = "cpu",
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """(r, t), each (B,): two independent logit-normal draws sigmoid(N(mu, sigma)) (paper: mu
    -0.4, sigma 1.0), r set to t on the first ``flow_matching_fraction`` of the batch (paper:
    half), then sorted so r <= t. The order is the reference's (modeling_imf_attnres.py
    ``_sample_tr``): r = t comes before the sort, so on the flow-matching half t is one
    logit-normal draw, not the larger of two."""
    draws = torch.randn(2, batch, generator=generator, device=device) * sigma + mu
    t, r = torch.sigmoid(draws)
    equal = torch.arange(batch, device=device) < int(flow_matching_fraction * batch)
    r = torch.where(equal, t, r)
    return torch.minimum(t, r), torch.maximum(t, r)


def expand_like(times: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(B,) -> (B, 1, ..., 1), broadcastable against z."""
    return times.view(-1, *([1] * (z.dim() - 1)))


@dataclass
class IMFLossTerms:
    loss: torch.Tensor  # scalar
    u: torch.Tensor  # (B, ...) average velocity, with gradient
    du_dt: torch.Tensor  # (B, ...) total derivative along (v_theta, 0, 1), detached
    compound: torch.Tensor  # V = u + (t - r) du_dt
    target: torch.Tensor  # v_g = e - x


def imf_loss(velocity_fn: VelocityFn, x: torch.Tensor, noise: torch.Tensor,
             r: torch.Tensor, t: torch.Tensor, loss: str = "pseudo_huber",
             delta: float = 1.0) -> IMFLossTerms:
    """The iMF loss of clean samples ``x`` (B, ...) with ``noise`` like x and times r <= t."""
    x, noise, r, t = x.float(), noise.float(), r.float(), t.float()  # JVP and loss in fp32
    t_b, r_b = expand_like(t, x), expand_like(r, x)
    z_t = (1.0 - t_b) * x + t_b * noise
    target = noise - x
    with torch.no_grad():
        v_theta = velocity_fn(z_t, t, t)  # the network's own instantaneous velocity
    u, du_dt = jvp(velocity_fn, (z_t, r, t),
                   (v_theta.detach(), torch.zeros_like(r), torch.ones_like(t)))
    du_dt = du_dt.detach()
    compound = u + (t_b - r_b) * du_dt
    error = compound - target
    per_element = pseudo_huber(error, delta) if loss == "pseudo_huber" else error.pow(2)
    return IMFLossTerms(per_element.mean(), u, du_dt, compound, target)


def flow_matching_loss(velocity_fn: VelocityFn, x: torch.Tensor, noise: torch.Tensor,
                       t: torch.Tensor, loss: str = "pseudo_huber", delta: float = 1.0,
                       ) -> torch.Tensor:
    """Plain flow matching (Lipman et al., 2023): regress u(z_t, t, t) onto e - x."""
    t_b = expand_like(t, x)
    z_t = (1.0 - t_b) * x + t_b * noise
    error = velocity_fn(z_t, t, t) - (noise - x)
    return (pseudo_huber(error, delta) if loss == "pseudo_huber" else error.pow(2)).mean()


def grid(steps: int, batch: int, device: torch.device | str,
         ) -> tuple[torch.Tensor, torch.Tensor]:
    """The sampler's times 1 -> ... -> 0 (``steps`` + 1 of them) and a (B,) vector of ones
    that makes a time a batch's column of it."""
    return (torch.linspace(1.0, 0.0, steps + 1, device=device),
            torch.ones(batch, device=device))


@torch.no_grad()
def sample(velocity_fn: VelocityFn, noise: torch.Tensor, steps: int,
           instantaneous: bool = False) -> torch.Tensor:
    """Few-step Mean Flow sampling on the grid 1 -> ... -> 0 (paper: 2 steps, 1 -> 0.5 -> 0):
    z_r = z_t - (t - r) u(z_t, r, t). With ``instantaneous``, each step uses u(z_t, t, t)
    instead: Euler integration of the instantaneous velocity, the flow-matching sampler."""
    z = noise
    grid_, ones = grid(steps, noise.shape[0], noise.device)
    for t, r in zip(grid_[:-1], grid_[1:], strict=True):
        start = t if instantaneous else r
        z = z - (t - r) * velocity_fn(z, ones * start, ones * t)
    return z


def sample_euler(velocity_fn: VelocityFn, noise: torch.Tensor, steps: int) -> torch.Tensor:
    """Flow matching's sampler: ``steps`` Euler steps of u(z, t, t)."""
    return sample(velocity_fn, noise, steps, instantaneous=True)
