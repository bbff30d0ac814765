"""ReactVLA behind the policy protocol: ``make_policy("reactvla", checkpoint=DIR)``."""

from __future__ import annotations

import numpy as np
import torch

from ..common.guidance import sample_flow_guided
from ..common.noise import normal
from ..common.policy import CheckpointPolicy, GuidedSampling
from .checkpoint import load_checkpoint
from .imf import sample


class ReactVLAPolicy(GuidedSampling, CheckpointPolicy):
    """Runs a trained ReactVLA checkpoint: one encoding and ``inference_steps`` network
    evaluations per call, returning the first ``n_action_steps`` of the predicted chunk
    (the checkpoint's, paper K = 8, by default; ``n_action_steps=16``, the horizon H, returns
    the whole prediction: docs/plans/reactivity.md, step C). ``weak_checkpoint=DIR``: a
    weaker model of the same inputs and outputs (an earlier checkpoint of the same run, as
    the Kinetix benchmark's ``weak_step``) for ``infer_samples(obs, n, weak=True)``, the
    forward contrast of ``--executor bid:k=K``."""

    name = "reactvla"
    loader = staticmethod(load_checkpoint)

    def __init__(self, checkpoint: str | None = None, device: str = "cpu",
                 inference_steps: int | None = None, seed: int = 0, batch_rows: int = 0,
                 fast: bool = False, encoder_dtype: str | None = None,
                 compile: bool = False, n_action_steps: int | None = None,
                 weak_checkpoint: str | None = None):
        super().__init__(checkpoint, device, seed, batch_rows)
        self.weak_model = None if weak_checkpoint is None else \
            load_weak(self, weak_checkpoint, WEAK_FIELDS)
        self.n_action_steps = self.config.n_action_steps if n_action_steps is None \
            else n_action_steps
        if isinstance(self.n_action_steps, bool) or not isinstance(self.n_action_steps, int) \
                or not 1 <= self.n_action_steps <= self.config.horizon:
            raise ValueError(f"n_action_steps must be an integer in 1..{self.config.horizon}"
                             f" (the horizon), got {self.n_action_steps!r}")
        self.inference_steps = inference_steps or self.config.inference_steps
        if self.inference_steps < 1:
            raise ValueError(f"inference_steps must be at least 1, got {self.inference_steps}")
        # Faster inference, each equal to a stated tolerance rather than bit for bit
        # (tests/test_reactvla_inference.py): fused attention and one image-encoder pass for
        # every camera (fast), the frozen encoders in bfloat16 as the authors run them
        # (encoder_dtype=bfloat16), and the action transformer through torch.compile, which
        # on a GPU captures CUDA graphs (compile).
        models = [self.model] + ([self.weak_model] if self.weak_model is not None else [])
        if fast:
            for model in models:
                model.fast_inference()
        if encoder_dtype is not None:
            dtypes = {"bfloat16": torch.bfloat16, "float16": torch.float16,
                      "float32": torch.float32}
            if encoder_dtype not in dtypes:
                raise ValueError(f"encoder_dtype must be one of {sorted(dtypes)}, got "
                                 f"{encoder_dtype!r}")
            for model in models:
                model.encoders_in(dtypes[encoder_dtype])
        if compile:
            mode = "reduce-overhead" if self.device.type == "cuda" else None
            self.model.transformer = torch.compile(self.model.transformer, mode=mode,
                                                   dynamic=False)

    def generate(self, batch: dict, generators) -> torch.Tensor:
        return self.model.generate(batch, self.inference_steps, generator=generators)

    def finish(self, row: torch.Tensor) -> np.ndarray:
        return row[: self.n_action_steps].float().cpu().numpy()

    def generate_guided(self, batch: dict, generators, target: torch.Tensor,
                        mask: torch.Tensor, max_guidance: float, guidance: str) -> torch.Tensor:
        """``ReactVLA.generate_guided`` with the guidance rule passed on (``infer_guided``,
        common/policy.py ``GuidedSampling``: ``capped``, each step's coefficient
        min(1, (t - r) w), or ``pigdm``, RTC's (t - r) w as published;
        policies/common/guidance.py): the observation encoded once, the noise drawn as
        ``generate`` draws it."""
        model = self.model
        condition = model.encode(batch)
        noise = normal((condition.shape[0], self.config.horizon, self.config.action_dim),
                       generators, condition.device)
        chunk = sample_flow_guided(model.velocity(condition), noise, self.inference_steps,
                                   target, mask, max_guidance, guidance)
        return model.normalizer.unnormalize("action", chunk)

    @torch.inference_mode()
    def infer_samples(self, obs: dict, n: int, weak: bool = False) -> np.ndarray:
        """``n`` chunks, (n, n_action_steps, action_dim), for one observation: the
        candidates of bidirectional decoding (executors/bid.py). One pass of batch ``n``
        per sampling step: the observation encoded once and its tokens repeated n times,
        the noise (n, H, d_a) drawn at once from the episode's generator, so every row is
        an independent draw; ``n = 1`` is ``infer``'s
        chunk bit for bit (with ``batch_rows`` 0, the default). ``weak``: from the weak
        model (``weak_checkpoint``), the observation history left as it was (call it before
        the strong call on the same observation). A call that fails leaves the session as
        it was (history, noise)."""
        model = sampling_model(self, weak)
        rows = sample_count(n)
        before = self.episode_state()
        try:
            # ReactVLA.generate with the observation encoded once and its tokens repeated
            condition = model.encode(sample_batch(self, obs, weak))
            condition = condition.expand(rows, *condition.shape[1:]).contiguous()
            noise = normal((rows, self.config.horizon, self.config.action_dim),
                           self.generator, condition.device)
            steps = self.inference_steps
            velocity = model.grid_velocity(condition, steps) if model.keep_time_tokens \
                else model.velocity(condition)
            output = model.normalizer.unnormalize("action", sample(velocity, noise, steps))
        except Exception:
            self.restore_episode_state(before)
            raise
        return np.stack([self.finish(row) for row in output])


# The configuration a weak checkpoint must share with the policy's own: the same inputs
# (the batch is built once, by the strong model's settings) and the same chunk.
WEAK_FIELDS = ("horizon", "action_dim", "state_dim", "cameras", "image_size",
               "use_env_state", "env_state_dim", "n_obs")


def load_weak(policy: CheckpointPolicy, folder: str, fields: tuple[str, ...]):
    """The weak model of ``weak_checkpoint=folder``, loaded as the policy's own is;
    ValueError, one line, where it takes other inputs or gives another chunk."""
    from pathlib import Path

    if not Path(folder).is_dir():
        raise FileNotFoundError(f"{policy.name} weak_checkpoint {folder!r} is not a folder")
    weak, _ = type(policy).loader(folder, policy.device)
    for name in fields:
        mine, theirs = getattr(policy.config, name, None), getattr(weak.config, name, None)
        if mine != theirs:
            raise ValueError(f"{policy.name} weak_checkpoint {folder!r} does not fit the "
                             f"checkpoint: {name} {theirs!r}, the checkpoint's {mine!r}")
    return weak


def sampling_model(policy: CheckpointPolicy, weak: bool):
    if not weak:
        return policy.model
    if policy.weak_model is None:
        raise ValueError(f"{policy.name} infer_samples(weak=True) needs the policy built with "
                         "weak_checkpoint=DIR (--policy-kwargs weak_checkpoint=DIR)")
    return policy.weak_model


def sample_count(n: object) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"infer_samples n must be a whole number >= 1, got {n!r}")
    return int(n)


def sample_batch(policy: CheckpointPolicy, obs: dict, weak: bool) -> dict:
    """``policy.batch(obs)``; for the weak model with the observation history restored
    after, so that the strong call on the same observation sees it once."""
    if not weak:
        return policy.batch(obs)
    observed, history = policy._observed, list(policy.history)
    try:
        return policy.batch(obs)
    finally:
        policy._observed = observed
        policy.history.clear()
        policy.history.extend(history)
