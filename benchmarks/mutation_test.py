"""Mutation testing of the learned policies: plant one-line bugs, one at a time, and see
which test catches each.

    python benchmarks/mutation_test.py                      # every policy
    python benchmarks/mutation_test.py --policy reactvla    # one policy
    python benchmarks/mutation_test.py --bug "fast path"    # the bugs whose text has this

Each mutation replaces one exact line fragment of the package (it must occur exactly once)
in a scratch copy of the repository, then runs that policy's test files there with pytest
(-x, stopping at the first failure). A mutation is "caught" when the tests fail, and the
first failing test is named. The unmutated copy must pass first, and the scratch copy must be
the one imported (checked), or the run stops. Prints a Markdown table; exit 1 if any mutation
survived.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from stamp import stamp

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    policy: str
    bug: str  # what the planted bug does
    path: str  # relative to the repository root
    old: str
    new: str


R = "reactvla_bench/policies/reactvla/"
A = "reactvla_bench/policies/act/"
D = "reactvla_bench/policies/diffusion/"
X = "reactvla_bench/executors/"
N = "reactvla_bench/policies/common/normalize.py"
C = "reactvla_bench/convergence.py"
MUTATIONS = [
    # --- ReactVLA: the bugs the reproduction issue lists, and a few more
    Mutation("reactvla", "iMF tangent taken along r instead of t", R + "imf.py",
             "(v_theta.detach(), torch.zeros_like(r), torch.ones_like(t))",
             "(v_theta.detach(), torch.ones_like(r), torch.zeros_like(t))"),
    Mutation("reactvla", "original MeanFlow tangent (the sample's e - x, not v_theta)",
             R + "imf.py", "(v_theta.detach(), torch.zeros_like(r)",
             "(target.detach(), torch.zeros_like(r)"),
    Mutation("reactvla", "compound velocity with the wrong sign", R + "imf.py",
             "compound = u + (t_b - r_b) * du_dt", "compound = u - (t_b - r_b) * du_dt"),
    Mutation("reactvla", "gradient through du/dt (no stop-gradient)", R + "imf.py",
             "    du_dt = du_dt.detach()\n", "\n"),
    Mutation("reactvla", "sampler uses the instantaneous velocity", R + "imf.py",
             "start = t if instantaneous else r", "start = t"),
    Mutation("reactvla", "sampler steps toward noise", R + "imf.py",
             "z = z - (t - r) * velocity_fn", "z = z + (t - r) * velocity_fn"),
    Mutation("reactvla", "r = t set after sorting (t the larger of two draws)",
             R + "imf.py", "    t, r = torch.sigmoid(draws)\n",
             "    t, r = torch.sigmoid(draws).sort(dim=0, descending=True).values\n"),
    Mutation("reactvla", "time-sampling sigma ignored", R + "imf.py",
             "* sigma + mu", "+ mu"),
    Mutation("reactvla", "time-sampling sigma of the paper preset changed",
             R + "configuration_reactvla.py", "time_sigma: float = 1.0",
             "time_sigma: float = 0.8"),
    Mutation("reactvla", "backbone returns its last branch instead of the sum",
             R + "attnres.py", "return torch.stack(branches).sum(dim=0)",
             "return branches[-1]"),
    Mutation("reactvla", "uniform depth mixer (pseudo-query ignored)", R + "attnres.py",
             '"d,nbld->nbl", self.pseudo_query, keys',
             '"d,nbld->nbl", 0 * self.pseudo_query, keys'),
    Mutation("reactvla", "no key normalisation in the depth mixer", R + "attnres.py",
             "keys = rms_normalize(branches, self.eps)", "keys = branches"),
    Mutation("reactvla", "inference backbone returns its last branch", R + "attnres.py",
             "return values.sum(dim=0)", "return values[-1]"),
    Mutation("reactvla", "inference backbone's keys not normalised", R + "attnres.py",
             "keys[m] = rms_normalize(out, mixer.eps)", "keys[m] = out"),
    Mutation("reactvla", "instruction tokens kept across training", R + "modeling_reactvla.py",
             'self.__dict__.pop("_text_cache", None)  # the weights may change now', "pass"),
    Mutation("reactvla", "r and t tokens swapped", R + "modeling_reactvla.py",
             "[time_r, time_t, condition, actions]", "[time_t, time_r, condition, actions]"),
    Mutation("reactvla", "generated actions not unnormalised", R + "modeling_reactvla.py",
             "chunk = sample(velocity, noise, steps)\n        return self.normalizer.unnormalize("
             '"action", chunk)', "chunk = sample(velocity, noise, steps)\n        return chunk"),
    Mutation("reactvla", "the sampler grid's kept time tokens swapped (r for t)",
             R + "modeling_reactvla.py", "time_tokens(ones * r, ones * t)",
             "time_tokens(ones * t, ones * r)"),
    Mutation("reactvla", "kept time tokens stale after a weight update",
             R + "modeling_reactvla.py", "key = (steps, batch, str(device), versions)",
             "key = (steps, batch, str(device))"),
    Mutation("reactvla", "RoPE tables kept whatever the sequence length",
             R + "attnres.py", "key = (length, str(device), dtype, torch.is_inference_mode_",
             "key = (str(device), dtype, torch.is_inference_mode_"),
    Mutation("reactvla", "fast path: q and k swapped out of the packed product",
             R + "attnres.py", "q, k, v = qkv.split", "k, q, v = qkv.split"),
    Mutation("reactvla", "fast path: gate and up swapped out of the packed product",
             R + "attnres.py", "gate, up = F.linear", "up, gate = F.linear"),
    Mutation("reactvla", "fast path: packed weights stale after a weight update",
             R + "attnres.py", "(w.data_ptr(), w._version)", "(w.data_ptr(),)"),
    Mutation("reactvla", "fast path: token-major mixing weights normalised over tokens",
             R + "attnres.py", "mixer.pseudo_query).softmax(dim=-1)",
             "mixer.pseudo_query).softmax(dim=0)"),
    Mutation("reactvla", "fast path: last branch returned instead of the sum",
             R + "attnres.py", "return values.sum(dim=1).view", "return values[:, -1].view"),
    Mutation("reactvla", "training actions not normalised", R + "modeling_reactvla.py",
             'actions = self.normalizer.normalize("action", batch["actions"])',
             'actions = batch["actions"]'),
]

X = "reactvla_bench/executors/"
MUTATIONS += [
    # --- ACT
    Mutation("act", "ensembling weights newest first", A + "policy.py",
             "np.stack([c[step - s] for s, c in self.chunks])",
             "np.stack([c[step - s] for s, c in self.chunks][::-1])"),
    Mutation("act", "ensembling weights exp(+m i)", X + "chunking.py",
             "weights = np.exp(-m * np.arange(count))", "weights = np.exp(m * np.arange(count))"),
    Mutation("act", "ensembling weights not normalised", X + "chunking.py",
             "return weights / weights.sum()", "return weights"),
    Mutation("act", "inference samples z from the prior instead of its mean",
             A + "modeling_act.py",
             'latent = batch["state"].new_zeros(batch["state"].shape[0], self.config.latent_dim)',
             'latent = torch.randn(batch["state"].shape[0], self.config.latent_dim)'),
    Mutation("act", "generated actions not unnormalised", A + "modeling_act.py",
             'return self.normalizer.unnormalize("action", self(batch, latent))',
             "return self(batch, latent)"),
    Mutation("act", "state not normalised", A + "modeling_act.py",
             '        state = self.normalizer.normalize("state", batch["state"])\n'
             "        features, positions",
             '        state = batch["state"]\n        features, positions'),
    Mutation("act", "positions added to the values too", A + "modeling_act.py",
             "self.attention(q, k, x, key_padding_mask",
             "self.attention(q, k, q, key_padding_mask"),
    Mutation("act", "KL with the wrong sign", A + "modeling_act.py",
             "(-0.5 * (1 + log_var - mu.pow(2) - log_var.exp()))",
             "(0.5 * (1 + log_var - mu.pow(2) - log_var.exp()))"),
    Mutation("act", "L1 over the padded steps too", A + "modeling_act.py",
             "((predicted - target).abs() * (~is_pad).unsqueeze(-1)).mean()",
             "(predicted - target).abs().mean()"),
    Mutation("act", "reparametrisation with sigma^2 for sigma", A + "modeling_act.py",
             "latent = mu + (0.5 * log_var).exp() * torch.randn_like(mu)",
             "latent = mu + log_var.exp() * torch.randn_like(mu)"),
    # --- Diffusion Policy
    Mutation("diffusion", "epsilon target replaced by the clean actions",
             D + "modeling_diffusion.py",
             "F.mse_loss(predicted, noise)", "F.mse_loss(predicted, actions)"),
    Mutation("diffusion", "forward noising with swapped coefficients", D + "schedulers.py",
             "abar.sqrt() * x0 + (1 - abar).sqrt() * noise",
             "(1 - abar).sqrt() * x0 + abar.sqrt() * noise"),
    Mutation("diffusion", "x_0 estimate with the wrong sign", D + "schedulers.py",
             "(sample - math.sqrt(1 - abar) * eps)", "(sample + math.sqrt(1 - abar) * eps)"),
    Mutation("diffusion", "DDIM step away from the noise direction", D + "schedulers.py",
             "math.sqrt(abar_prev) * x0 + math.sqrt(1 - abar_prev) * eps",
             "math.sqrt(abar_prev) * x0 - math.sqrt(1 - abar_prev) * eps"),
    Mutation("diffusion", "DDPM posterior mean with alpha_t for abar_prev", D + "schedulers.py",
             "(math.sqrt(abar_prev) * beta_t / (1 - abar_t)) * x0",
             "(math.sqrt(alpha_t) * beta_t / (1 - abar_t)) * x0"),
    Mutation("diffusion", "inference timesteps in ascending order", D + "schedulers.py",
             "return [i * ratio for i in range(steps)][::-1]",
             "return [i * ratio for i in range(steps)]"),
    Mutation("diffusion", "generated actions not unnormalised", D + "modeling_diffusion.py",
             'return self.normalizer.unnormalize("action", x)', "return x"),
    Mutation("diffusion", "image features dropped from the condition",
             D + "modeling_diffusion.py",
             "features.append(encoder(frames).view(batch_size, n_obs, -1))",
             "features.append(0 * encoder(frames).view(batch_size, n_obs, -1))"),
    Mutation("diffusion", "random crop at inference", D + "modeling_diffusion.py",
             "random=self.training)", "random=True)"),
    Mutation("diffusion", "state not normalised", D + "modeling_diffusion.py",
             'state = self.normalizer.normalize("state", batch["state"])',
             'state = batch["state"]'),
    # --- reactivity (issue 31): executors of version 2, guidance, metrics, sweep grid
    Mutation("reactivity", "a starved step sends the chunk's last action (version 1)",
             X + "base.py", "        if 0 <= j < len(chunk):\n",
             "        if 0 <= j:\n            j = min(j, len(chunk) - 1)\n"),
    Mutation("reactivity", "async calls one step late (> for >=)", X + "chunking.py",
             "        if t >= due[1]:", "        if t > due[1]:"),
    Mutation("reactivity", "rtc's prefix starts one action late", X + "rtc.py",
             "prefix = chunk[t - self._origin:]", "prefix = chunk[t - self._origin + 1:]"),
    Mutation("reactivity", "a chunk that covers one step too few counts as feasible",
             X + "base.py", "return previous_origin + len(previous) >= t",
             "return previous_origin + len(previous) >= t - 1"),
    Mutation("reactivity", "the executor is told the true next delay", "reactvla_bench/harness.py",
             "                    expected = delays.expected() if oracle else delays.estimate()",
             "                    expected = delays.expected()"),
    Mutation("reactivity", "a held step ends its chunk's run (no boundary after a hold)",
             "reactvla_bench/motion.py", "            hold_steps += n\n",
             "            hold_steps += n\n            owner = -1\n"),
    Mutation("reactivity", "guidance not capped at 1 per step (pigdm as the default)",
             "reactvla_bench/policies/common/guidance.py",
             'if guidance == "capped" and step_length * weight > 1.0:',
             'if guidance == "capped" and step_length * weight > 3.0:'),
    Mutation("reactivity", "the sweep's feasibility off by one", "reactvla_bench/cli.py",
             "(d > s or d > h - s):", "(d > s or d >= h - s):"),
    Mutation("reactivity", "the budget anchored to the 0-latency point, not sync",
             "reactvla_bench/reactivity.py",
             "budget, beyond = curve.budget(None if anchor is None else anchor.value)",
             "budget, beyond = curve.budget(None)"),
    # --- executor runs (Executor.run): a shortcut that must send what asking sends
    Mutation("reactivity", "hold's run outlasts its share by a step", X + "chunking.py",
             "None if self._share is None else self._arrived + self._share)",
             "None if self._share is None else self._arrived + self._share + 1)"),
    Mutation("reactivity", "async's run reaches into the step of its next call",
             X + "chunking.py", "self._plan(self._chunk, expected_delay)[1])",
             "self._plan(self._chunk, expected_delay)[1] + 1)"),
    Mutation("reactivity", "a run starts with the action already sent", X + "base.py",
             "        start = t + 1 - self._origin", "        start = t - self._origin"),
    Mutation("reactivity", "a run overlooks the executor's pending chunk", X + "base.py",
             "stop = min(stop, pending[0] - self._origin)",
             "stop = min(stop, pending[0] - self._origin + 1)"),
    Mutation("reactivity", "the loop runs into the arrival of the call in flight",
             "reactvla_bench/harness.py", "left = min(left, busy_until - 1 - steps)",
             "left = min(left, busy_until - steps)"),
    Mutation("reactivity", "a run's actions do not age", "reactvla_bench/harness.py",
             "keep((block, left, source, age + 1))", "keep((block, left, source, age))"),
    Mutation("reactivity", "an episode that ends inside a run keeps its unsent commands",
             "reactvla_bench/harness.py",
             "        if left:  # the episode ended inside a run",
             "        if False:  # the episode ended inside a run"),
    # --- the execution metrics of issue 31, item 5: one planted bug each
    Mutation("metrics", "hold fraction counts the executed steps", "reactvla_bench/motion.py",
             'out["hold_fraction"] = hold_steps / steps',
             'out["hold_fraction"] = (steps - hold_steps) / steps'),
    Mutation("metrics", "effective rate counts steps, not chunks", "reactvla_bench/motion.py",
             'out["effective_rate_hz"] = len(chunks) / (steps * period_s)',
             'out["effective_rate_hz"] = (steps - hold_steps) / (steps * period_s)'),
    Mutation("metrics", "a run's ages all its first's", "reactvla_bench/motion.py",
             "age if n == 1 else n * age + n * (n - 1) / 2", "age if n == 1 else n * age"),
    Mutation("metrics", "action age averaged over held steps too", "reactvla_bench/motion.py",
             "float(age_sum) / (steps - hold_steps)", "float(age_sum) / steps"),
    Mutation("metrics", "boundary jump measured one step late", "reactvla_bench/motion.py",
             "[t - 1 for t in change], axis=0", "[t - 2 for t in change], axis=0"),
    Mutation("metrics", "jerk from the second difference", "reactvla_bench/motion.py",
             "third = second[1:] - second[:-1]", "third = second"),
    Mutation("metrics", "prefix error summed, not averaged, over the delay",
             X + "base.py", "(np.add.reduceat(distances, starts) / counts).tolist()",
             "np.add.reduceat(distances, starts).tolist()"),
    Mutation("metrics", "reaction at the last crossing, not the first",
             "reactvla_bench/envs/roboimi/suite.py",
             "return int(hit[0]) if hit.size else None",
             "return int(hit[-1]) if hit.size else None"),
    Mutation("metrics", "an unmeasured reaction counted as never", "reactvla_bench/reactivity.py",
             'missed = sum(1 for row in members if row.get("reacted") == "0")',
             'missed = sum(1 for row in members if row.get("reacted") != "1")'),
    Mutation("metrics", "time to success not censored at the steps played",
             "reactvla_bench/reactivity.py",
             'float(row["steps_to_success"] or row["steps"])',
             'float(row["steps_to_success"] or 0)'),
    # --- the harness's own work per chunk and per step, made cheaper for issue 31, item 6
    Mutation("harness", "the chunk's finiteness test always passes",
             "reactvla_bench/harness.py", "total = np.vdot(array, array)", "total = 0.0"),
    Mutation("harness", "the last run of reward terms not counted", "reactvla_bench/harness.py",
             "        if repeats:  # the last run of reward terms\n",
             "        if False:  # the last run of reward terms\n"),
    Mutation("harness", "a run's reward terms kept as the env's dict, not copied",
             "reactvla_bench/harness.py", "seen, repeats = dict(terms), 0",
             "seen, repeats = terms, 0"),
    Mutation("harness", "a held step is not told the last command sent",
             "reactvla_bench/harness.py", "action = hold(env, last)",
             "action = hold(env, None)"),
    Mutation("harness", "array-valued reward terms end the episode", "reactvla_bench/harness.py",
             "if not isinstance(value, _NUMBERS) or not value > 0:",
             "if not value or not isinstance(value, _NUMBERS):"),
    Mutation("diffusion", "the window product in kernel-major order, not the kernel's layout",
             D + "unet.py", "rows = windows.permute(0, 2, 1, 3)",
             "rows = windows.permute(0, 2, 3, 1)"),
    Mutation("diffusion", "the window product pads one side only", D + "unet.py",
             "windows = F.pad(x, (pad, pad)).unfold(2, kernel, 1)",
             "windows = F.pad(x, (2 * pad, 0)).unfold(2, kernel, 1)"),
    # --- the normaliser's rule for constant dimensions (Diffusion Policy's)
    Mutation("normalizer", "constant-dimension threshold 1e-6, not the reference's 1e-4",
             N, "RANGE_EPS = 1e-4", "RANGE_EPS = 1e-6"),
    Mutation("normalizer", "a constant dimension centred a unit above its value", N,
             "torch.where(constant, first, first + span)", "first + span"),
    Mutation("normalizer", "an older checkpoint loaded with the new rule", N,
             "state_dict.setdefault(eps, torch.tensor(LEGACY_RANGE_EPS, dtype=torch.float64))",
             "state_dict.setdefault(eps, torch.tensor(RANGE_EPS, dtype=torch.float64))"),
    Mutation("normalizer", "the rule not read back from the checkpoint", N,
             "self._eps, self._hold = float(state_dict[eps]), bool(float(state_dict[hold]))",
             "self._hold = bool(float(state_dict[hold]))"),
    # --- the stopping rules (issue 32)
    Mutation("convergence", "any rise of the success rate counts as a gain", C,
             "return value >= bar + rule.success_gain - 1e-12", "return value > bar"),
    Mutation("convergence", "one stalled score stops the run", C,
             "stalled = all(count >= rule.window", "stalled = any(count >= rule.window"),
    Mutation("convergence", "the window one snapshot longer", C,
             "all(count >= rule.window for", "all(count > rule.window for"),
    Mutation("convergence", "the samplers' ratio inverted", C,
             "ratio = chosen.ddim_error / chosen.ddpm_error",
             "ratio = chosen.ddpm_error / chosen.ddim_error"),
    Mutation("convergence", "the earlier snapshot selected on a tie", C,
             "key=lambda p: (p.success, p.step))", "key=lambda p: (p.success, -p.step))"),
    Mutation("convergence", "a run at its budget not labelled", C,
             "if not converged and last >= budget:", "if False:"),
    Mutation("convergence", "the bar stays at the first measurement", C,
             "            bar, at = value, point.step\n", "            at = point.step\n"),
    # --- the metrics after each episode in fewer NumPy calls (issue 31, item 6)
    Mutation("metrics", "the jerk's second difference a sum", "reactvla_bench/motion.py",
             "second = first[1:] - first[:-1]", "second = first[1:] + first[:-1]"),
    Mutation("metrics", "a run's commands from its second row", "reactvla_bench/motion.py",
             "else command[:n]\n", "else command[1:n + 1]\n"),
    Mutation("metrics", "the prefix means summed from the wrong rows", X + "base.py",
             "starts = [0, *itertools.accumulate(counts[:-1])]",
             "starts = [0, *itertools.accumulate(counts[1:])]"),
    Mutation("metrics", "the default feasibility one step lenient", X + "base.py",
             "if (end < t) if feasible is None", "if (end < t - 1) if feasible is None"),
    Mutation("metrics", "the reaction threshold below the start", "reactvla_bench/envs/roboimi/"
             "suite.py", "along >= along[0] + threshold", "along >= along[0] - threshold"),
    Mutation("metrics", "a one-coordinate move of the tool chain along x", "reactvla_bench/"
             "envs/roboimi/kinematics.py", '("shift", int(moved[0]),', '("shift", 0,'),
    # --- Diffusion Policy's gripper ablations (issue 32)
    Mutation("gripper", "the margin only above the range", N,
             "        low[index] -= margin * width\n", "\n"),
    Mutation("gripper", "the margin on every index, whatever is named", N,
             "index = list(dims) if dims else slice(None)", "index = slice(None)"),
    Mutation("gripper", "the training loop fits no margin", "reactvla_bench/policies/"
             "common/training.py", 'getattr(model, "normalizer_margins", dict)()', "{}"),
    Mutation("gripper", "dropped readings seen at inference", D + "modeling_diffusion.py",
             "        if config.state_drop:\n            state[", "        if config.state_drop "
             "and self.training:\n            state["),
    Mutation("gripper", "reading noise at inference too", D + "modeling_diffusion.py",
             "noisy = self.training and config.state_noise > 0", "noisy = config.state_noise > 0"),
    Mutation("gripper", "reading noise on every index", D + "modeling_diffusion.py",
             "dims = list(config.state_noise_dims)", "dims = slice(None)"),
    Mutation("labels", "every snapshot of a judged run given the run's label", C,
             "        if steps == selected:\n", "        if True:\n"),
    Mutation("labels", "the budget's last step not flagged", C,
             "if isinstance(budget, int) and steps >= budget:",
             "if isinstance(budget, int) and steps > budget:"),
    Mutation("labels", "epochs from steps over samples, not times the batch", C,
             'where += f", {steps * batch / samples:.0f} epochs"',
             'where += f", {steps / samples:.0f} epochs"'),
    Mutation("labels", "the oldest row's label wins", "reactvla_bench/summary.py",
             'newest[key] = row["training"]',
             'newest[key] = newest.get(key) or row["training"]'),
    Mutation("labels", "compare's report without the training of its sides",
             "reactvla_bench/compare.py", "        if trained:\n            lines +=",
             "        if False:\n            lines +="),
    Mutation("labels", "no training notes in the tables", "reactvla_bench/leaderboard.py",
             "return [training_notes(table, shown) for table, shown in _tables_for(aggs, kind)]",
             "return [table for table, shown in _tables_for(aggs, kind)]"),
    Mutation("labels", "a table given every env's labels", "reactvla_bench/leaderboard.py",
             "covered(known[kind].env_ids()))]", "list(aggs))]"),
    Mutation("labels", "a note per row, repeated", "reactvla_bench/leaderboard.py",
             "    notes = list(dict.fromkeys(notes))\n", "\n"),
    Mutation("gripper", "the margin widens a dimension under the constant rule", N,
             "        width = torch.where(width < self._eps, torch.zeros_like(width), width)\n",
             "\n"),
    Mutation("labels", "an older run's last snapshot not flagged", C,
             "if isinstance(last, int) and steps >= last:", "if False:"),
    # --- the rules for constant dimensions (issue 32: why Diffusion Policy never succeeded)
    Mutation("normalizer", "a constant dimension passes the model's output on", N,
             "            if out and self._hold:", "            if False:"),
    Mutation("normalizer", "the rule for the way out on the way in too", N,
             "            if out and self._hold:", "            if self._hold:"),
    Mutation("normalizer", "a checkpoint without the rule given it", N,
             "torch.tensor(LEGACY_HOLD_CONSTANTS, dtype=torch.float64)",
             "torch.tensor(1.0, dtype=torch.float64)"),
    Mutation("normalizer", "range_eps not kept", N,
             "torch.tensor(float(range_eps), dtype=torch.float64)",
             "torch.tensor(RANGE_EPS, dtype=torch.float64)"),
    Mutation("gripper", "Diffusion Policy's range_eps not passed on", D + "modeling_diffusion.py",
             "Normalizer(dims, range_eps=config.range_eps)", "Normalizer(dims)"),
    Mutation("gripper", "reading noise of variance state_noise, not its sd",
             D + "modeling_diffusion.py", "state[..., dims] += config.state_noise * torch",
             "state[..., dims] += config.state_noise ** 0.5 * torch"),
]


def baseline_tests(prefixes: tuple[str, ...]) -> list[str]:
    """The tests of test_baseline_oracles.py whose names start with one of ``prefixes``."""
    path = "tests/test_baseline_oracles.py"
    names = re.findall(r"^def (test_\w+)", (ROOT / path).read_text(), flags=re.M)
    return [f"{path}::{name}" for name in names if name.startswith(prefixes)
            or name == "test_every_model_normalises_its_state_input"]


TESTS = {
    "reactvla": ["tests/test_reactvla.py", "tests/test_reactvla_oracles.py",
                 "tests/test_reactvla_inference.py", *baseline_tests(("test_reactvla_",))],
    "act": ["tests/test_act.py", *baseline_tests(("test_act_",))],
    "diffusion": ["tests/test_diffusion.py",
                  *baseline_tests(("test_dp_", "test_diffusion_policy_"))],
    "reactivity": ["tests/test_executors.py", "tests/test_reactivity.py",
                   "tests/test_guidance_calibration.py", "tests/test_results_v2.py"],
    "harness": ["tests/test_harness.py::test_check_chunk",
                "tests/test_harness.py::test_a_held_step_repeats_the_last_command_sent",
                "tests/test_harness.py::"
                "test_reward_terms_are_counted_step_by_step_whatever_the_env_does_with_its_dict",
                "tests/test_roboimi_scores.py"],
    "metrics": ["tests/test_executors.py::test_the_motion_metrics_of_a_hand_made_episode",
                "tests/test_executors.py::test_the_executor_counters_of_hand_made_arrivals",
                "tests/test_executors.py::test_the_motion_metrics_of_runs_as_the_harness_records_them",
                "tests/test_executors.py::test_the_prefix_error_of_a_hand_made_episode",
                "tests/test_reactivity.py",
                "tests/test_roboimi_dynamic.py::"
                "test_reaction_steps_on_a_hand_made_command_sequence",
                "tests/test_roboimi_dynamic.py::test_the_batched_tool_chain_is_mujocos_forward_"
                "kinematics",
                "tests/test_roboimi_dynamic.py::test_the_tool_chain_on_a_made_up_arm_with_what_"
                "roboimis_lack"],
    "normalizer": ["tests/test_normalize.py"],
    "convergence": ["tests/test_convergence.py"],
    "gripper": ["tests/test_gripper_ablations.py"],
    "labels": ["tests/test_training_labels.py", "tests/test_compare.py"],
}


def scratch_copy(into: Path) -> None:
    for name in ("reactvla_bench", "tests", "benchmarks"):
        shutil.copytree(ROOT / name, into / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, into / name)


def run_tests(where: Path, tests: list[str]) -> tuple[bool, str]:
    env = {**os.environ, "PYTHONPATH": str(where), "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                           "-o", "addopts=", *tests], cwd=where, env=env,
                          capture_output=True, text=True)
    failed = re.findall(r"^FAILED (\S+)", proc.stdout, flags=re.M)
    errors = re.findall(r"^ERROR (\S+)", proc.stdout, flags=re.M)
    first = (failed or errors or [""])[0]
    return proc.returncode == 0, first.split("::", 1)[-1] if first else proc.stdout[-300:]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", nargs="+", choices=sorted(TESTS), default=sorted(TESTS))
    parser.add_argument("--bug", default="",
                        help="only the planted bugs whose description contains this text")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if m.policy in args.policy and args.bug in m.bug]
    if not chosen:
        parser.error(f"no planted bug of {' '.join(args.policy)} matches --bug {args.bug!r}")
    args.policy = sorted({m.policy for m in chosen})
    print(stamp("mutation testing"))
    print("| policy | planted bug | file | caught by |\n|---|---|---|---|")
    survived = 0
    with tempfile.TemporaryDirectory(prefix="mutants-") as tmp:
        base = Path(tmp) / "base"
        scratch_copy(base)
        check = subprocess.run([sys.executable, "-c", "import reactvla_bench; "
                                "print(reactvla_bench.__file__)"], cwd=base,
                               env={**os.environ, "PYTHONPATH": str(base)},
                               capture_output=True, text=True).stdout.strip()
        if not check.startswith(str(base)):
            print(f"error: the scratch copy is not the one imported ({check})", file=sys.stderr)
            return 2
        for policy in args.policy:
            ok, detail = run_tests(base, TESTS[policy])
            if not ok:
                print(f"error: {policy}'s tests fail before any mutation: {detail}",
                      file=sys.stderr)
                return 2
        for mutation in chosen:
            work = Path(tmp) / "mutant"
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(base, work)
            target = work / mutation.path
            text = target.read_text()
            if text.count(mutation.old) != 1:
                print(f"error: {mutation.path}: the fragment for '{mutation.bug}' occurs "
                      f"{text.count(mutation.old)} times, not once", file=sys.stderr)
                return 2
            mutated = text.replace(mutation.old, mutation.new)
            try:  # a bug that does not compile proves nothing of the tests
                compile(mutated, str(target), "exec")
            except SyntaxError as error:
                print(f"error: '{mutation.bug}' does not compile ({error.msg}, line "
                      f"{error.lineno})", file=sys.stderr)
                return 2
            target.write_text(mutated)
            passed, first = run_tests(work, TESTS[mutation.policy])
            survived += passed
            caught = "**survived**" if passed else f"`{first}`"
            print(f"| {mutation.policy} | {mutation.bug} | {Path(mutation.path).name} | "
                  f"{caught} |", flush=True)
    print(f"\n{len(chosen) - survived} of {len(chosen)} caught")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
