"""``rtc``: real-time chunking (Black, Galliker and Levine 2025, arXiv 2506.07339).

While a chunk computes, the robot keeps executing the previous one; RTC generates the next
chunk by guided inpainting so that it agrees with the previous chunk's actions for the
steps it overlaps: fully for the first ``d`` (executed while it computes), with a weight
that decays over the rest of the overlap. The executor does the bookkeeping and the
weights (this module, torch-free); the policy does the guided sampling through its
``infer_guided(obs, prefix, weights, max_guidance, guidance)`` method
(``reactvla_bench/policies/common/guidance.py``).

Formulas from the authors' benchmark, Physical-Intelligence/real-time-chunking-kinetix:
``src/model.py`` (``get_prefix_weights``, ``FlowPolicy.realtime_action``) and
``src/eval_flow.py`` (the loop, ``max_guidance_weight = 5.0``, the ``exp`` schedule).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from .chunking import AsyncExecutor

SCHEDULES = ("exp", "linear", "ones", "zeros")
MAX_GUIDANCE = 5.0  # eval_flow.py: max_guidance_weight (LeRobot's RTC config uses 10.0)


def prefix_weights(start: int, end: int, total: int, schedule: str = "exp") -> np.ndarray:
    """The soft mask over a chunk of ``total`` actions (model.py ``get_prefix_weights``):
    1 for the first ``start`` (the delay d), decaying to 0 at ``end`` (the overlap with the
    previous chunk, H - s in the paper), 0 from ``end`` on; ``start`` is lowered to ``end``
    where it exceeds it. With start=2, end=6, total=10 and ``linear``:
    1, 1, 4/5, 3/5, 2/5, 1/5, 0, 0, 0, 0; ``exp`` maps each w to w (e^w - 1) / (e - 1);
    ``ones`` is 1 up to ``end``; ``zeros`` is 1 up to ``start`` (hard masking)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    start = min(start, end)
    index = np.arange(total)
    if schedule == "ones":
        w = np.ones(total)
    elif schedule == "zeros":
        w = (index < start).astype(np.float64)
    else:
        w = np.clip((start - 1 - index) / (end - start + 1) + 1, 0.0, 1.0)
        if schedule == "exp":
            w = w * np.expm1(w) / (math.e - 1)
    return np.where(index >= end, 0.0, w)


def guidance_weight(tau: float, max_guidance: float = MAX_GUIDANCE) -> float:
    """RTC's guidance weight at flow time ``tau`` (0 noise, 1 data): min(beta,
    (1 - tau) / tau * (tau^2 + (1 - tau)^2) / (1 - tau)^2), beta at tau = 0
    (model.py ``realtime_action``: inv_r2, c = nan_to_num((1 - t) / t, posinf=beta)).
    The constant is (tau^2 + (1 - tau)^2) / (tau (1 - tau)), the same at tau and 1 - tau,
    and grows without bound at both ends: beta there."""
    if tau <= 0.0 or tau >= 1.0:
        return max_guidance
    inv_r2 = (tau ** 2 + (1 - tau) ** 2) / (1 - tau) ** 2
    return min((1 - tau) / tau * inv_r2, max_guidance)


GUIDANCE = ("capped", "pigdm")  # policies/common/guidance.py: the weight's calibration


class RTCExecutor(AsyncExecutor):
    """``rtc``: soft-masked real-time chunking as the Kinetix benchmark runs it
    (``RealtimeMethodConfig``): a call every ``s`` steps (default ``"d"``, ``max(1,
    d_hat)``), as ``async``; the rest of the current chunk, ``H - s`` actions planned for
    steps ``t, t + 1, ...``, is the prefix the new chunk is guided towards, weighted by
    ``prefix_weights(d_hat, H - s, H - s, schedule)`` (model.py ``get_prefix_weights(d,
    H - s, H, "exp")`` over the new chunk; its weights past the prefix are 0), ``d_hat``
    the executor's delay estimate; the new chunk starts at its action ``d``. ``beta`` caps
    the guidance weight (eval_flow.py ``max_guidance_weight = 5.0``); ``guidance`` picks its
    calibration (``capped``: the step's weight capped at 1, right for 1- and 2-step
    samplers; ``pigdm``: RTC's own, which assumes a posterior-mean denoiser). The first
    chunk of an episode is sampled unguided. With ``s`` below ``d_hat`` the prefix is
    shorter than the delay, and at ``s = H - d_hat`` (version 1's cadence) the soft part
    is empty: hard masking."""

    name = "rtc"
    summary = "real-time chunking: the new chunk inpainted to agree with the old one"
    needs = "infer_guided"
    fixed_schedule: ClassVar[str | None] = None

    def __init__(self, s: Any = None, horizon: Any = None, beta: float = MAX_GUIDANCE,
                 schedule: str | None = None, guidance: str = "capped", **options: Any):
        if s is None and horizon is None:
            s = "d"
        super().__init__(s=s, horizon=horizon, **options)
        if not (isinstance(beta, int | float) and math.isfinite(beta) and beta >= 0):
            raise ValueError(f"{self.name} beta must be a finite number >= 0, got {beta!r}")
        if self.fixed_schedule is not None:
            if schedule is not None:
                raise ValueError(f"{self.name} is the {self.fixed_schedule!r} schedule; it "
                                 "takes no schedule option")
            schedule = self.fixed_schedule
        schedule = "exp" if schedule is None else schedule
        if schedule not in SCHEDULES:
            raise ValueError(f"{self.name} schedule must be one of {', '.join(SCHEDULES)}, "
                             f"got {schedule!r}")
        if guidance not in GUIDANCE:
            raise ValueError(f"{self.name} guidance must be one of {', '.join(GUIDANCE)}, "
                             f"got {guidance!r}")
        self.beta, self.schedule, self.guidance = float(beta), schedule, guidance

    def infer(self, policy: Any, obs: dict, t: int, expected_delay: int) -> Any:
        chunk = self._chunk
        if chunk is None or t - self._origin >= len(chunk):
            return policy.infer(obs)
        prefix = chunk[t - self._origin:]  # the actions planned for steps t, t + 1, ...
        weights = prefix_weights(expected_delay, len(prefix), len(prefix), self.schedule)
        if not weights.any():
            # a prefix that weighs nothing guides nothing (hard masking at d_hat = 0): the
            # unguided call, which returns what the guided one would, bit for bit
            # (tests/test_rtc.py), without its vector-Jacobian products
            return policy.infer(obs)
        return policy.infer_guided(obs, prefix, weights.astype(np.float32), self.beta,
                                   guidance=self.guidance)


class HardExecutor(RTCExecutor):
    """``hard``: RTC with hard masking (the Kinetix benchmark's ``hard_masking``
    ablation): the same guided call, with weight 1 on the first ``d_hat`` actions of the
    prefix and 0 on the rest (the ``zeros`` schedule)."""

    name = "hard"
    summary = "RTC with hard masking: guided to the old chunk's first d actions only"
    fixed_schedule = "zeros"
