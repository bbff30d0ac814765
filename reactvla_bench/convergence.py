"""When a training run has stopped improving: each reference method's stopping rule, its
verdict on a run's learning curve, and the label every table shows beside the run's rows
(docs/architecture.md, "Training until convergence").

The references train a fixed budget and keep their best checkpoints (Diffusion Policy:
5,000 epochs for low-dimensional tasks, rollouts every 50 epochs, the top checkpoints by test
score, real-stanford/diffusion_policy ``config/train_diffusion_unet_lowdim_workspace.yaml``;
ACT: the lowest validation loss, tonyzhaozh/act ``imitate_episodes.py``). A CPU cannot afford
their budgets, so a run here is trained with a snapshot every ``K`` steps on the schedule of a
budget and scored as each snapshot is made (``benchmarks/train_until_converged.py``); it
stops when its method's rule says it stopped improving, and a run that reaches its budget
first is labelled *not converged*. The rules are ours; their figures are stated here and in
every label:

- a snapshot **improves** a score when it beats the score's value at its last improvement
  by the rule's gain (so that slow progress adds up): validation success by at least
  ``success_gain`` (0.05: one episode of 20), validation loss by at least ``loss_gain`` of
  that value (relative);
- the run **stalls** when none of the last ``window`` snapshots improved any watched score;
- Diffusion Policy also needs its samplers to agree: at the selected snapshot the offline
  action error of 10 DDIM steps within ``sampler_factor`` of 100 DDPM steps' (a converged
  epsilon model gives about the same error under both; an under-trained one does not);
- a run is **converged** when it stalls (and, for DP, its samplers agree).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

SCORES = ("success", "val_loss")  # success: higher is better; val_loss: lower


@dataclass(frozen=True)
class Point:
    """One snapshot's figures: validation success in [0, 1], validation loss, and (for DP)
    the offline joint error under DDIM-10 and DDPM-100; None where not measured."""

    step: int
    success: float | None = None
    val_loss: float | None = None
    ddim_error: float | None = None
    ddpm_error: float | None = None


@dataclass(frozen=True)
class StoppingRule:
    method: str
    watch: tuple[str, ...]  # the scores whose improvement keeps the run going
    select: str  # the score that picks the snapshot: "success" or "val_loss"
    window: int = 5  # snapshots without improvement before the run stops
    success_gain: float = 0.05
    loss_gain: float = 0.02
    sampler_factor: float | None = None  # DP: DDIM-10 error / DDPM-100 error at most this

    def __post_init__(self):
        if not self.watch or any(score not in SCORES for score in self.watch):
            raise ValueError(f"a rule watches some of {SCORES}, got {self.watch}")
        if self.select not in SCORES:
            raise ValueError(f"a rule selects by one of {SCORES}, got {self.select!r}")
        if self.window < 1:
            raise ValueError(f"window must be >= 1 snapshot, got {self.window}")

    def describe(self) -> str:
        gains = {"success": f"success +{self.success_gain:g}",
                 "val_loss": f"validation loss -{self.loss_gain:.0%}"}
        text = (f"no gain ({', '.join(gains[s] for s in self.watch)}) over {self.window} "
                f"snapshots; selected by {self.select.replace('_', ' ')}")
        if self.sampler_factor is not None:
            text += f"; DDIM-10 error within {self.sampler_factor:g}x DDPM-100's"
        return text


# Diffusion Policy and ReactVLA select by rollouts (their references keep the best test
# score); ACT by validation loss (its reference's rule). The gains and windows are ours.
RULES = {
    "diffusion": StoppingRule("diffusion", watch=("success", "val_loss"), select="success",
                              sampler_factor=1.5),
    "reactvla": StoppingRule("reactvla", watch=("success", "val_loss"), select="success"),
    "act": StoppingRule("act", watch=("val_loss",), select="val_loss", loss_gain=0.01),
}


@dataclass(frozen=True)
class Verdict:
    converged: bool
    step: int  # the selected snapshot's
    last_step: int  # the last snapshot judged
    reason: str  # one line: why it is (not) converged
    last_gains: dict[str, int | None]  # per watched score, the step of its last improvement
    sampler_ratio: float | None = None  # DP: DDIM-10 / DDPM-100 error at the selected step

    def fields(self) -> dict[str, Any]:
        return asdict(self)


def improved(score: str, value: float, bar: float | None, rule: StoppingRule) -> bool:
    """Whether ``value`` improves on ``bar``, the score at the run's last improvement (None:
    the first measurement, which sets it)."""
    if bar is None:
        return True
    if score == "success":
        return value >= bar + rule.success_gain - 1e-12  # success counts in episodes
    return value <= bar * (1.0 - rule.loss_gain)


def last_gain(score: str, points: Sequence[Point], rule: StoppingRule) -> int | None:
    """The step of the last snapshot that improved ``score`` on its value at the improvement
    before (so that slow progress adds up to a gain); None where it was never measured."""
    bar, at = None, None
    for point in points:
        value = getattr(point, score)
        if value is not None and improved(score, value, bar, rule):
            bar, at = value, point.step
    return at


def select(points: Sequence[Point], rule: StoppingRule) -> Point:
    """The snapshot the rule picks: the highest validation success (the later on a tie, as
    ``benchmarks/learning_curves.py``'s rollouts rule) or the lowest validation loss."""
    scored = [p for p in points if getattr(p, rule.select) is not None]
    if not scored:
        raise ValueError(f"no snapshot has a {rule.select.replace('_', ' ')}")
    if rule.select == "success":
        return max(scored, key=lambda p: (p.success, p.step))
    return min(scored, key=lambda p: (p.val_loss, p.step))  # the earlier, as learning_curves


def judge(rule: StoppingRule, points: Iterable[Point], budget: int) -> Verdict:
    """The rule's verdict on a run's snapshots so far (any order), trained on a schedule of
    ``budget`` steps."""
    points = sorted(points, key=lambda p: p.step)
    if not points:
        raise ValueError("no snapshot to judge")
    chosen = select(points, rule)
    last = points[-1].step
    steps = [p.step for p in points]
    gains = {score: last_gain(score, points, rule) for score in rule.watch}
    # snapshots after each score's last gain; none where it was never measured (the rule
    # cannot say that a score it has not seen stalled)
    quiet = {score: len(steps) - (steps.index(at) + 1) if at is not None else 0
             for score, at in gains.items()}
    stalled = all(count >= rule.window for count in quiet.values())
    ratio = None
    if rule.sampler_factor is not None and chosen.ddim_error is not None \
            and chosen.ddpm_error is not None and chosen.ddpm_error > 0:
        ratio = chosen.ddim_error / chosen.ddpm_error
    agree = rule.sampler_factor is None or (ratio is not None and ratio <= rule.sampler_factor)
    if stalled and agree:
        reason = (f"converged by its rule at step {last}: no gain over the last "
                  f"{rule.window} snapshots")
    elif stalled:
        reason = ("stalled, but its samplers disagree: DDIM-10 / DDPM-100 error "
                  + ("not measured" if ratio is None else f"{ratio:.2f}") +
                  f" (at most {rule.sampler_factor:g})")
    else:
        waiting = ", ".join(
            f"{s.replace('_', ' ')} not measured" if gains[s] is None else
            f"{s.replace('_', ' ')} gained at step {gains[s]}, {quiet[s]} snapshots ago"
            for s in rule.watch if quiet[s] < rule.window)
        reason = f"still improving ({waiting})"
    converged = stalled and agree
    if not converged and last >= budget:
        reason = f"not converged: the budget of {budget} steps ran out, {reason}"
    return Verdict(converged, chosen.step, last, reason, gains, ratio)


def label(verdict: Verdict, *, epochs: float | None, wall_s: float | None,
          rule: StoppingRule) -> str:
    """The line beside a run's rows in every table: how far it trained and whether its rule
    says it converged."""
    done = "converged" if verdict.converged else "NOT converged"
    parts = [f"{verdict.last_step} steps"]
    if epochs is not None:
        parts.append(f"{epochs:.0f} epochs")
    if wall_s is not None:
        parts.append(f"{wall_s / 3600:.1f} h")
    ratio = "" if verdict.sampler_ratio is None else \
        f", DDIM-10/DDPM-100 error {verdict.sampler_ratio:.2f}"
    return (f"{done} ({', '.join(parts)}; selected step {verdict.step}{ratio}): "
            f"{verdict.reason}. Rule: {rule.describe()}.")


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def checkpoint_training(checkpoint: str | None) -> str:
    """One line on how far the weights at ``checkpoint`` (a run's folder, or one of its
    snapshots ``RUN/snapshots/step_N``) trained, for the results' ``training`` column: the
    run's label (``convergence.json``, written by ``benchmarks/train_until_converged.py``)
    where its rule judged it; else its steps (and epochs, where the checkpoint records its
    samples) and that no rule judged it, "the last step of its budget" where it is one.
    "" where there is no checkpoint folder with a training record (a scripted policy, a
    served one). Reads JSON files only."""
    if not checkpoint:
        return ""
    folder = Path(checkpoint)
    meta = _read_json(folder / "config.json")
    if meta is None or not isinstance(meta.get("train_steps"), int):
        return ""
    steps, samples, batch = meta["train_steps"], meta.get("train_samples"), \
        meta.get("batch_size")
    where = f"{steps} steps"
    if isinstance(samples, int) and samples > 0 and isinstance(batch, int):
        where += f", {steps * batch / samples:.0f} epochs"
    run = folder.parents[1] if folder.parent.name == "snapshots" else folder
    judged = _read_json(run / "convergence.json")
    if judged is not None and isinstance(judged.get("label"), str):
        selected = (judged.get("verdict") or {}).get("step")
        if steps == selected:
            return judged["label"]
        return f"{where}, not the selected snapshot of its run: {judged['label']}"
    budget = meta.get("schedule_steps")
    if isinstance(budget, int) and steps >= budget:
        return (f"{where}, the last step of its {budget}-step budget: convergence not "
                "judged by a rule, NOT shown to have converged")
    if budget is None:  # checkpoints from before the schedule was recorded: the run's steps
        top = _read_json(run / "config.json")
        last = top.get("train_steps") if top else None
        if isinstance(last, int) and steps >= last:
            return (f"{where}, the last step of its run (its budget is not recorded): "
                    "convergence not judged by a rule, NOT shown to have converged")
    return f"{where}: convergence not judged by a rule"
