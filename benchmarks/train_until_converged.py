"""Train a learned policy until its stopping rule says it stopped improving, across
interruptions and machines.

    python benchmarks/train_until_converged.py --policy diffusion \\
        --data demos/dynamic/PickJump.hdf5 --val-data demos/dynamic/PickJump-val.hdf5 \\
        --out ck/dynamic/PickJump/diffusion-state-s0-eps --config state \\
        --config-kwargs range_eps=0.001 \\
        --env RoboIMI-PickJump-v1 --env-kwargs obs_mode=state --val-seed 500 \\
        --every 2000 --budget 60000

The run trains on the schedule of ``--budget`` steps (``reactvla-bench train --steps BUDGET
--stop-at N --resume --snapshots``), stopping every ``--every`` steps to score the new
snapshot: ``--val-episodes`` validation rollouts (seeds ``--val-seed`` on, the policy's own
sampler), the validation loss of ``OUT/training/log.csv`` and, for Diffusion Policy, the offline
joint error of 10 DDIM and 100 DDPM steps on the first ``--offline-demos`` validation demos
(``benchmarks/offline_action_error.py``'s measure). Then the method's rule
(``reactvla_bench/convergence.py``) judges the curve; the run stops when it converged or when
the budget ran out. Every figure is kept as it is made (``OUT/convergence.csv``, the
rollouts in ``OUT/convergence_rollouts.csv``), so a run stopped anywhere resumes where it
was, on this machine or another that has ``OUT``.

At the end (and after every snapshot) ``OUT/convergence.json`` holds the verdict and the
label every table shows beside the run's rows; ``OUT/selected.json`` (the form of
``benchmarks/learning_curves.py``, with ``training``: the label, steps, epochs, wall-clock
and the rule) names the selected snapshot. ``--judge-only`` trains nothing: it scores the
snapshots already made (of a run trained elsewhere) and judges them.

``--prune`` deletes, after each verdict, every scored snapshot but the one the rule selects
now: the rule takes the best validation success, the later on a tie, so a snapshot it has
passed over can never be selected again, and the run folder keeps its resume state
(``OUT/training``, the latest EMA weights), its figures and one snapshot. That is the state to
commit where a run must go on on another machine (Diffusion Policy's state model: about
90 MB), rather than a snapshot every ``--every`` steps.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
from offline_action_error import chunk_errors, read_demos

from reactvla_bench.cli import TRAINERS, parse_key_values
from reactvla_bench.config import RunConfig
from reactvla_bench.convergence import RULES, Point, judge, label
from reactvla_bench.evaluate import evaluate
from reactvla_bench.policies.common.training import read_log

COLUMNS = ("step", "success", "val_loss", "ddim_error", "ddpm_error")


def read_points(path: Path) -> dict[int, Point]:
    if not path.is_file():
        return {}
    with path.open(newline="") as handle:
        return {int(row["step"]): Point(int(row["step"]), **{
            key: float(row[key]) if row[key] else None for key in COLUMNS[1:]})
            for row in csv.DictReader(handle)}


def append_point(path: Path, point: Point) -> None:
    fresh = not path.is_file()
    with path.open("a", newline="") as handle:
        writer = csv.writer(handle)
        if fresh:
            writer.writerow(COLUMNS)
        writer.writerow([point.step] + ["" if getattr(point, key) is None
                                        else f"{getattr(point, key):.6g}"
                                        for key in COLUMNS[1:]])


def offline_error(policy: str, snapshot: Path, demos: list[dict], env_id: str,
                  instruction: str, **kwargs) -> float:
    """The mean absolute joint error of the executed actions along the demos' states
    (``offline_action_error.chunk_errors``; the grippers, indices 7 and 15, left out)."""
    import torch

    from reactvla_bench.registry import make_policy

    torch.manual_seed(0)
    model = make_policy(policy, checkpoint=str(snapshot), **kwargs)
    errors = []
    for demo in demos:
        errors += chunk_errors(model, demo, env_id, instruction)[0]
    every = np.array(errors)
    joints = [i for i in range(every.shape[1]) if i not in (7, 15)]
    return float(every[:, joints].mean())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, choices=sorted(RULES))
    parser.add_argument("--data", nargs="+", required=True)
    parser.add_argument("--val-data", nargs="+", required=True)
    parser.add_argument("--out", required=True, help="the run's folder")
    parser.add_argument("--config", default="state")
    parser.add_argument("--config-kwargs", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--env", required=True)
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--val-seed", type=int, required=True, help="first validation seed")
    parser.add_argument("--val-episodes", type=int, default=20)
    parser.add_argument("--every", type=int, default=2000, help="steps between snapshots")
    parser.add_argument("--budget", type=int, required=True, help="the schedule's steps")
    parser.add_argument("--offline-demos", type=int, default=5,
                        help="Diffusion Policy: validation demos of the samplers' errors")
    parser.add_argument("--device", default="cpu", help="of training, rollouts and errors")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="of training (default: the configuration's)")
    parser.add_argument("--workers", type=int, default=1, help="of the rollouts")
    parser.add_argument("--batch-episodes", type=int, default=1,
                        help="rollouts each worker plays at once (run --batch-episodes; "
                             "keep one value for the whole of a run: its curve compares "
                             "snapshots)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="of each rollout (default: the env's step limit)")
    parser.add_argument("--prune", action="store_true",
                        help="delete the scored snapshots the rule can no longer select")
    parser.add_argument("--judge-only", action="store_true",
                        help="train nothing: score and judge the snapshots already made")
    args = parser.parse_args()
    if args.every < 1 or args.budget < args.every or args.budget % args.every:
        raise SystemExit("error: --budget must be a whole multiple of --every (>= 1)")
    if args.workers < 1 or args.batch_episodes < 1 or (
            args.batch_size is not None and args.batch_size < 1) or (
            args.max_steps is not None and args.max_steps < 1):
        raise SystemExit("error: --workers, --batch-episodes, --batch-size and --max-steps "
                         "must be >= 1")
    for path in [*args.data, *args.val_data]:
        if not Path(path).is_file():
            raise SystemExit(f"error: demonstration file {path!r} does not exist")
    rule = RULES[args.policy]
    run = Path(args.out)
    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    overrides = parse_key_values(args.config_kwargs, "--config-kwargs")
    points_path = run / "convergence.csv"
    points = read_points(points_path)
    if (run / "config.json").is_file():
        meta = json.loads((run / "config.json").read_text())
        # a cosine schedule of another length would jump the learning rate back up
        planned = meta.get("schedule_steps")
        if planned is not None and planned != args.budget:
            raise SystemExit(f"error: {run} is trained on a schedule of {planned} steps; "
                             f"--budget {args.budget} would change it (start a new run)")
        # a resumed run keeps its batch and its configuration: refuse what would change them
        # (the configuration is read back from the run, an override would be ignored)
        batch = meta.get("batch_size")
        if args.batch_size is not None and batch is not None and batch != args.batch_size:
            raise SystemExit(f"error: {run} is trained at batch {batch}; --batch-size "
                             f"{args.batch_size} would change it (start a new run)")
        trained = meta.get("config", {})
        for key, value in overrides.items():
            if json.dumps(trained.get(key)) != json.dumps(value):
                raise SystemExit(f"error: {run} is trained with {key}="
                                 f"{json.dumps(trained.get(key))}; --config-kwargs {key}="
                                 f"{json.dumps(value)} would change it (start a new run)")
    demos = env_id = instruction = None
    verdict = None
    for target in range(args.every, args.budget + 1, args.every):
        snapshot = run / "snapshots" / f"step_{target:06d}"
        # a step already scored needs neither its snapshot nor training (a fresh clone
        # may hold only the selected snapshot and the figures)
        if target not in points and not (snapshot / "config.json").is_file():
            if args.judge_only:
                break
            if points and not (run / "training" / "training_state.json").is_file():
                # the figures of a run whose training state is gone (a clone that has only
                # the committed figures): training again from step 0 would mix two runs
                raise SystemExit(f"error: {run} has scored snapshots but no training state "
                                 f"to go on from ({run / 'training'}); train a new run")
            module, _, function = TRAINERS[args.policy].partition(":")
            train = getattr(importlib.import_module(module), function)
            train(args.data, str(run), config_name=args.config, steps=args.budget,
                  batch_size=args.batch_size, device=args.device,
                  resume=True, seed=args.seed, checkpoint_every=args.every,
                  val_data=args.val_data, snapshots=True, stop_at=target, **overrides)
            if not (snapshot / "config.json").is_file():
                raise SystemExit(f"error: training did not make {snapshot} (is the run's "
                                 "training state past it? score its snapshots with "
                                 "--judge-only)")
        if target not in points:
            report = evaluate(RunConfig(
                policy=args.policy, env_id=args.env, out=str(run / "convergence_rollouts.csv"),
                checkpoint=str(snapshot), episodes=args.val_episodes, seed=args.val_seed,
                env_kwargs=env_kwargs, workers=args.workers, device=args.device,
                max_steps=args.max_steps, batch_episodes=args.batch_episodes))
            if report.interrupted or report.missing:
                print(f"error: the rollouts of {snapshot} did not finish; run again to "
                      "resume them", file=sys.stderr)
                return 130
            if report.errors:
                print(f"error: an episode of {snapshot} failed; see "
                      f"{run / 'convergence_rollouts.csv'}", file=sys.stderr)
                return 3
            success = float(np.mean([int(row["success"]) for row in report.rows]))
            log = {int(row["step"]): row for row in read_log(run)}
            loss = log.get(target, {}).get("val_loss") or None
            if loss is None:
                raise SystemExit(f"error: {run / 'training' / 'log.csv'} has no validation "
                                 f"loss at step {target}")
            ddim = ddpm = None
            if rule.sampler_factor is not None:
                if demos is None:
                    env_id, instruction, demos = read_demos(args.val_data[0])
                    demos = demos[: args.offline_demos]
                # DDPM over every training timestep (the reference's sampler: 100 in the
                # state config), DDIM over 10 of them
                timesteps = json.loads((snapshot / "config.json").read_text())["config"][
                    "train_timesteps"]
                ddim = offline_error(args.policy, snapshot, demos, env_id, instruction,
                                     sampler="ddim", inference_steps=min(10, timesteps),
                                     device=args.device)
                ddpm = offline_error(args.policy, snapshot, demos, env_id, instruction,
                                     sampler="ddpm", inference_steps=timesteps,
                                     device=args.device)
            points[target] = Point(target, success, None if loss is None else float(loss),
                                   ddim, ddpm)
            append_point(points_path, points[target])
        verdict = judge(rule, [p for step, p in points.items() if step <= target],
                        args.budget)
        final = verdict.converged or target == args.budget
        write_verdict(run, rule, verdict, args, final)
        if args.prune:
            prune(run, [step for step in points if step <= target], verdict.step)
        point = points[target]
        print(f"step {target}: success {point.success:.2f}, val loss {point.val_loss}, "
              f"DDIM/DDPM error {point.ddim_error}/{point.ddpm_error}: {verdict.reason}",
              flush=True)
        if final:
            break
    if verdict is None:
        raise SystemExit(f"error: {run} has no snapshot to judge")
    print(json.loads((run / "convergence.json").read_text())["label"])
    return 0


def prune(run: Path, judged: list[int], selected: int) -> None:
    """Delete the snapshots of the judged steps but ``selected`` (``--prune``)."""
    for step in judged:
        snapshot = run / "snapshots" / f"step_{step:06d}"
        if step != selected and snapshot.is_dir():
            shutil.rmtree(snapshot)


def write_verdict(run: Path, rule, verdict, args, final: bool) -> None:
    """The verdict and its label (``convergence.json``, after every snapshot); once the run
    is done (converged, or its budget spent), ``selected.json``."""
    meta = json.loads((run / "config.json").read_text())  # the run's latest checkpoint
    samples, batch = meta.get("train_samples"), meta.get("batch_size")
    epochs = verdict.last_step * batch / samples if samples and batch else None
    log = {int(row["step"]): row for row in read_log(run)}
    wall = float(log[verdict.last_step]["wall_s"]) if verdict.last_step in log else None
    text = label(verdict, epochs=epochs, wall_s=wall, rule=rule)
    training = {"label": text, "converged": verdict.converged, "steps": verdict.last_step,
                "epochs": epochs, "wall_s": wall, "budget": args.budget, "every": args.every,
                "rule": rule.describe(), "verdict": verdict.fields()}
    (run / "convergence.json").write_text(json.dumps(training, indent=1) + "\n")
    if not final:
        return  # a run in progress has no selection yet
    chosen = read_points(run / "convergence.csv")[verdict.step]
    (run / "selected.json").write_text(json.dumps({
        "snapshot": str(run / "snapshots" / f"step_{verdict.step:06d}"), "step": verdict.step,
        "rule": "rollouts" if rule.select == "success" else "val_loss",
        "validation_score": 100.0 * (chosen.success or 0.0), "score": "success",
        "val_loss": "" if chosen.val_loss is None else f"{chosen.val_loss:.5f}",
        "training": training}, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
