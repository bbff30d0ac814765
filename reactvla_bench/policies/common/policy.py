"""The part of every learned policy that is not its model: loading a checkpoint folder,
declaring the observations it needs, checking the env's spaces against what it was trained
on, seeding its noise per episode, turning observations into a batch of tensors (with an
observation history where the model takes ``n_obs`` > 1 steps), and batched inference:
``fork`` makes another session on the same weights, ``infer_batch`` answers several
sessions' observations in one forward pass (``serve --max-batch``), each row prepared on its
own so that a malformed observation fails its own request alone."""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..base import Guide, TaskSpec, row_answer
from .guidance import check_guidance, guidance_target


class CheckpointPolicy:
    """Base of ``ReactVLAPolicy``, ``ACTPolicy`` and ``DiffusionPolicy``. A subclass sets
    ``name`` and ``loader`` (folder, device -> (model, meta)) and writes ``generate``
    (a batch and one noise generator per row -> the model's (B, ...) output) and ``finish``
    (one row of it -> the chunk to execute); ``infer`` and ``infer_batch`` are theirs."""

    name = ""
    loader: Callable[[str, torch.device], tuple[torch.nn.Module, dict]]

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", seed: int = 0,
                 batch_rows: int = 0):
        if checkpoint is None:
            raise ValueError(f"policy {self.name!r} needs --checkpoint DIR (a folder written by "
                             f"reactvla-bench train --policy {self.name})")
        if not Path(checkpoint).is_dir():
            raise FileNotFoundError(f"{self.name} checkpoint {checkpoint!r} is not a folder")
        self.device = torch.device(device)
        self.model, self.meta = type(self).loader(checkpoint, self.device)
        self.config = self.model.config
        self.seed = seed
        if batch_rows < 0:
            raise ValueError(f"batch_rows must not be negative, got {batch_rows}")
        # With batch_rows B, every forward pass has B + 1 rows or more, the requests' and
        # copies of the first (pass_rows): a row's result then depends on nothing but its
        # own request, while BLAS rounds a batch of one differently from a batch of many
        # (serve --max-batch B).
        self.batch_rows = batch_rows
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.instruction = ""
        self.n_obs = getattr(self.config, "n_obs", 1)
        self.history: deque = deque(maxlen=self.n_obs)
        self._observed = False  # whether observe() has already added the current obs
        # No history to keep with one observation: the harness then skips observe().
        self.observes = self.n_obs > 1
        self.uses_images = getattr(self.config, "uses_images", bool(self.config.cameras))
        keys = ["state"]
        if self.uses_images:
            keys.insert(0, "images")
        if getattr(self.config, "use_env_state", False):
            keys.append("env_state")
        self.required_obs = tuple(keys)
        # Ask the env for frames of the size the model was trained on: no resizing per call.
        self.env_kwargs = {"image_size": self.config.image_size} if self.uses_images \
            else {}

    # ------------------------------------------------------------------ inference

    def generate(self, batch: dict, generators: Sequence[torch.Generator]) -> torch.Tensor:
        raise NotImplementedError

    def finish(self, row: torch.Tensor) -> np.ndarray:
        raise NotImplementedError

    def infer(self, obs: dict) -> np.ndarray:
        return row_answer(self.infer_batch([(self, obs)])[0])

    @torch.inference_mode()
    def infer_batch(self, requests: Sequence[tuple[CheckpointPolicy, dict]]) -> list:
        """One forward pass for ``requests``, (session, observation) pairs of sessions that
        share this policy's model (``fork``; this one may be among them). Each session keeps
        its own history and noise: row i's noise comes from session i's generator, in the
        order its own ``infer`` would draw it.

        Each row is prepared on its own: a request whose observation cannot be turned into
        tensors gets its exception as its entry, its session left as it was, and the others
        go on in the pass (a server never runs a request twice, so a neighbour's bad
        observation must not fail a good one). A pass that fails raises, every session left
        as it was (history, noise)."""
        return self.one_pass(requests, lambda batch, generators, passed:
                             self.generate(batch, generators))

    def one_pass(self, requests: Sequence[tuple[CheckpointPolicy, dict]],
                 run: Callable[[dict, list, list[int]], torch.Tensor]) -> list:
        """``infer_batch``'s pass with ``run(batch, generators, passed)`` for the model's
        output (``passed``: the indices of the requests in the batch, in order; the batch
        and the generators padded to ``batch_rows``' pass, the padding last)."""
        sessions = [session for session, _ in requests]
        if any(session.model is not self.model for session in sessions):
            raise ValueError("infer_batch needs sessions forked from this policy")
        rows: list = [None] * len(requests)
        passed, parts, saved = [], [], []  # the rows in the pass, their batches, their state
        for i, (session, obs) in enumerate(requests):
            before = session.episode_state()
            try:
                parts.append(session.batch(obs))
            except KeyboardInterrupt:
                raise
            except BaseException as error:  # noqa: BLE001 - this row's observation, its own
                # fault, SystemExit included (a policy's stray sys.exit is its episode's row)
                session.restore_episode_state(before)
                rows[i] = error
                continue
            passed.append(i)
            saved.append(before)
        if not passed:
            return rows
        try:
            batch = collate(parts)
            generators = [sessions[i].generator for i in passed]
            if self.batch_rows:
                batch, generators = pad_rows(batch, generators,
                                             pass_rows(self.batch_rows, len(passed)),
                                             self.device)
            output = run(batch, generators, passed)
        except BaseException:
            for i, before in zip(passed, saved, strict=True):
                sessions[i].restore_episode_state(before)
            raise
        for j, i in enumerate(passed):
            try:
                rows[i] = sessions[i].finish(output[j])
            except KeyboardInterrupt:
                raise
            except BaseException as error:  # noqa: BLE001 - this row's own, its neighbours go on
                rows[i] = error
        return rows

    def episode_state(self) -> tuple:
        """What a request may change of this session before its pass: restored where the
        request or its pass fails, so that a failure leaves the session as it was."""
        return self._observed, list(self.history), self.generator.get_state()

    def restore_episode_state(self, state: tuple) -> None:
        observed, history, noise = state
        self._observed = observed
        self.history.clear()
        self.history.extend(history)
        self.generator.set_state(noise)

    def fork(self) -> CheckpointPolicy:
        """Another session of this policy: the same model and settings, not copied, and an
        episode state of its own (instruction, observation history, noise generator)."""
        twin = copy.copy(self)
        twin.generator = torch.Generator(device=self.device).manual_seed(self.seed)
        twin.history = deque(maxlen=self.n_obs)
        twin.instruction = ""
        twin._observed = False
        twin.fork_state()
        return twin

    def fork_state(self) -> None:
        """A subclass with more per-episode state gives a fresh fork its own here."""

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.model.parameters())

    def check_spaces(self, observation_space: Any, action_space: Any, env_id: str) -> None:
        """A clear error when the checkpoint was trained for other observations or actions."""
        config = self.config
        problems = []
        if action_space.shape != (config.action_dim,):
            problems.append(f"actions {action_space.shape} vs trained ({config.action_dim},)")
        spaces = observation_space.spaces
        if spaces["state"].shape != (config.state_dim,):
            problems.append(f"state {spaces['state'].shape} vs trained ({config.state_dim},)")
        if getattr(config, "use_env_state", False) and (
                "env_state" not in spaces
                or spaces["env_state"].shape != (config.env_state_dim,)):
            problems.append(f"env_state vs trained ({config.env_state_dim},)")
        if self.uses_images:
            available = set(spaces["images"].spaces) if "images" in spaces else set()
            missing = set(config.cameras) - available
            if missing:
                problems.append(f"cameras {sorted(missing)} missing")
        if problems:
            raise ValueError(f"{self.name} checkpoint (trained on {config.extras.get('env_id')})"
                             f" does not fit {env_id}: " + "; ".join(problems))

    def reset(self, task: TaskSpec) -> None:
        self.instruction = task.instruction
        self.generator.manual_seed(self.seed * 1_000_003 + (task.seed or 0))
        self.history.clear()
        self._observed = False

    def _tensors(self, obs: dict) -> dict:
        """One observation as (1, ...) tensors, images (1, 3, H, W) in [0, 1]."""
        config = self.config

        def as_tensor(key: str, size: int) -> torch.Tensor:
            value = np.asarray(obs[key], np.float32)
            if value.shape != (size,):  # checked here, so that it fails its own row alone
                raise ValueError(f"observation {key!r} has shape {value.shape}, the checkpoint "
                                 f"takes ({size},)")
            return torch.as_tensor(value, device=self.device)[None]

        out = {"state": as_tensor("state", config.state_dim)}
        if getattr(config, "use_env_state", False):
            out["env_state"] = as_tensor("env_state", config.env_state_dim)
        if self.uses_images:
            images = {}
            size = config.image_size
            for camera in config.cameras:
                frame = torch.as_tensor(np.asarray(obs["images"][camera]), device=self.device)
                if frame.ndim != 3 or frame.shape[-1] != 3:
                    raise ValueError(f"camera {camera!r} gives a frame of shape "
                                     f"{tuple(frame.shape)}, not (H, W, 3)")
                frame = frame.permute(2, 0, 1)[None].float() / 255.0  # (1, 3, H, W)
                if frame.shape[-1] != size or frame.shape[-2] != size:
                    frame = F.interpolate(frame, size=(size, size), mode="area")
                images[camera] = frame
            out["images"] = images
        return out

    def observe(self, obs: dict) -> None:
        """Every observation of the episode, in order (the harness calls this each step
        where the model takes n_obs > 1 observations: ``observes``)."""
        self._push(self._tensors(obs))
        self._observed = True

    def _push(self, current: dict) -> None:
        if not self.history:  # the first observation stands in for the steps before it
            self.history.extend([current] * (self.n_obs - 1))
        self.history.append(current)

    def batch(self, obs: dict) -> dict:
        """A batch of one: observations (1, ...), or (1, n_obs, ...) with the history of the
        last n_obs observations (``obs`` is added unless ``observe`` already had it)."""
        if self.n_obs == 1:
            return {**self._tensors(obs), "instruction": [self.instruction]}
        if not self._observed:
            self._push(self._tensors(obs))
        self._observed = False
        steps = list(self.history)
        first = steps[0]
        batch: dict[str, Any] = {"instruction": [self.instruction]}
        for key in first:
            if key == "images":
                batch[key] = {camera: torch.stack([s[key][camera] for s in steps], 1)
                              for camera in first[key]}
            else:
                batch[key] = torch.stack([s[key] for s in steps], 1)
        return batch


class GuidedSampling:
    """Real-time chunking's guided inference for a ``CheckpointPolicy`` that generates by
    flow or diffusion: ``infer_guided`` is a pass of one through ``infer_guided_batch``,
    which answers several sessions' guided requests in one pass per guidance setting, as
    ``infer_batch`` does (the same noise, rows prepared on their own, a row's fault its own).
    A subclass writes ``generate_guided`` (batch, generators, the normalised target and
    weights, max_guidance, guidance -> the model's (B, ...) output) and sets
    ``guide_offset``, the index of the horizon the prefix starts at."""

    guide_offset = 0

    def generate_guided(self, batch: dict, generators: Sequence[torch.Generator],
                        target: torch.Tensor, mask: torch.Tensor, max_guidance: float,
                        guidance: str) -> torch.Tensor:
        raise NotImplementedError

    def infer_guided(self, obs: dict, prefix: np.ndarray, weights: np.ndarray,
                     max_guidance: float, guidance: str = "capped") -> np.ndarray:
        """A chunk guided towards ``prefix`` (env actions for the steps from this
        observation on) under ``weights``: real-time chunking (executors/rtc.py), with
        ``guidance`` ``capped`` or ``pigdm`` (policies/common/guidance.py). As long as
        ``infer``'s chunk."""
        return row_answer(self.infer_guided_batch(
            [(self, obs, Guide(prefix, weights, max_guidance, guidance))])[0])

    @torch.no_grad()  # not inference_mode: the guidance differentiates through the network
    def infer_guided_batch(self, requests: Sequence[tuple[Any, dict, Guide]]) -> list:
        """``infer_batch`` for guided requests, (session, observation, ``Guide``) triples:
        one pass for the requests of each (max_guidance, guidance), each row guided towards
        its own prefix; a request whose guide is malformed fails alone."""
        rows: list = [None] * len(requests)
        groups: dict[tuple[float, str], list[int]] = {}
        targets: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        for i, (_, _, guide) in enumerate(requests):
            try:
                check_guidance(guide.guidance)
                targets[i] = guidance_target(self.model.normalizer.normalize, guide.prefix,
                                             guide.weights, self.config.horizon,
                                             self.guide_offset, self.device)
                key = (float(guide.max_guidance), guide.guidance)
            except Exception as error:  # noqa: BLE001 - this request's guide, its own fault
                rows[i] = error
                continue
            groups.setdefault(key, []).append(i)
        for (max_guidance, guidance), members in groups.items():
            def run(batch, generators, passed, members=members, max_guidance=max_guidance,
                    guidance=guidance):
                chosen = [targets[members[j]] for j in passed]
                target = torch.cat([t for t, _ in chosen])
                mask = torch.cat([m for _, m in chosen])
                extra = len(generators) - len(passed)  # batch_rows' padding
                if extra:
                    target, mask = fill_rows(target, extra), fill_rows(mask, extra)
                return self.generate_guided(batch, generators, target, mask, max_guidance,
                                            guidance)

            answers = self.one_pass([(requests[i][0], requests[i][1]) for i in members], run)
            for i, answer in zip(members, answers, strict=True):
                rows[i] = answer
        return rows


PASS_ROWS_MULTIPLE = 4


def pass_rows(batch_rows: int, requests: int) -> int:
    """How many rows a pass of ``requests`` has under ``batch_rows`` B (> 0): at least B
    and one spare, a copy of the first row, last, rounded up to a multiple of
    ``PASS_ROWS_MULTIPLE`` (4, 8, 12, ...). The shape of every pass is then the same, so a
    row's rounding cannot depend on its neighbours through BLAS blocking, and no request is
    ever the last row. Why the spare: torch's elementwise kernels vectorise a tensor's flat
    extent in blocks of two vectors and compute the remainder at its very end by scalar
    code (``vectorized_loop``, aten/src/ATen/native/cpu/Loops.h), which rounds
    transcendental functions differently (Diffusion's Mish: 3e-8, then carried through
    every sampling step); the remainder is under two vectors, 32 floats with AVX-512,
    within one row of any activation of these models. Why the multiple: with two or more
    threads MKL's GEMM splits an odd row count unevenly, and a row rounds by the part it
    falls in (ReactVLA, 5 rows on 2 threads: 1 of 128 elements off by 1.5e-8); measured
    invariant at 1, 2, 3, 4 and 8 threads (tests/test_batching.py and
    tests/test_hardening2_batching.py check ReactVLA, ACT and Diffusion, and LeRobot's act,
    diffusion and smolvla, in every position of a pass)."""
    rows = max(batch_rows, requests) + 1
    return -(-rows // PASS_ROWS_MULTIPLE) * PASS_ROWS_MULTIPLE


def pad_rows(batch: dict, generators: Sequence, rows: int, device: torch.device | str,
             ) -> tuple[dict, list]:
    """``batch`` filled up to ``rows`` rows with copies of its first (tensors along their
    first dimension, lists by their first item, dicts key by key), each copy drawing its
    noise from a generator of its own (the sessions' generators are not touched)."""
    extra = rows - len(generators)
    spare = [torch.Generator(device=device).manual_seed(0) for _ in range(extra)]
    return fill_rows(batch, extra), list(generators) + spare


def fill_rows(value: Any, extra: int) -> Any:
    """``value`` with ``extra`` copies of its first row added (see ``pad_rows``)."""
    if isinstance(value, torch.Tensor):
        return torch.cat([value, value[:1].expand(extra, *value.shape[1:])])
    if isinstance(value, dict):
        return {key: fill_rows(item, extra) for key, item in value.items()}
    if isinstance(value, list):
        return value + value[:1] * extra
    return value


def collate(batches: Sequence[dict]) -> dict:
    """Batches of one (``CheckpointPolicy.batch``) as one batch, rows in order."""
    first = batches[0]
    out: dict[str, Any] = {}
    for key, value in first.items():
        if key == "instruction":
            out[key] = [text for batch in batches for text in batch[key]]
        elif key == "images":
            out[key] = {camera: torch.cat([batch[key][camera] for batch in batches])
                        for camera in value}
        else:
            out[key] = torch.cat([batch[key] for batch in batches])
    return out
