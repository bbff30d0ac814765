"""The ``reactvla-bench`` command line.

Bad input (an unknown env id, a malformed option) prints one line naming the problem and
exits with status 2; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym

from . import __version__
from .errors import SettingError
from .registry import env_ids, silence_out_of_date_warnings
from .suites import DEFAULT_EPISODES

if TYPE_CHECKING:
    from .evaluate import RunConfig

EXIT_USAGE = 2
EXIT_INCOMPLETE = 3  # the run finished, but some episode ended in an error or has no row


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit status 2."""


def closest(name: str, choices: Sequence[str]) -> str:
    """' (did you mean X?)' for the nearest valid name, or ''."""
    match = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.4)
    return f" (did you mean {match[0]!r}?)" if match else ""


def check_env_id(env_id: str) -> str:
    """``env_id`` if it can be made: ours, or any registered Gymnasium id (providers such as
    gymnasium-robotics are imported on demand)."""
    from .registry import ensure_registered

    if not ensure_registered(env_id):
        known = env_ids()
        raise UsageError(f"unknown env id {env_id!r}{closest(env_id, list(gym.registry))}; "
                         f"ours: {', '.join(known)} (or any installed Gymnasium id)")
    return env_id


def parse_key_values(items: Sequence[str] | None, option: str) -> dict:
    """``["a=1", "b=state"]`` -> ``{"a": 1, "b": "state"}``; values are Python literals where
    they parse as one, else strings."""
    result = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or not key.isidentifier():
            raise UsageError(f"{option} expects key=value, got {item!r}")
        try:
            result[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            if text and text[0] in "([{'\"":  # meant as a literal, but not one
                raise UsageError(f"{option} {key}={text} is not a valid Python literal "
                                 "(a tuple is written (64, 64))") from None
            result[key] = text
    return result


def policy_kwargs_of(args: argparse.Namespace) -> dict:
    """``--policy-kwargs``, with ``trust_checkpoint=True`` for ``--trust-checkpoint`` (so
    the row records it), for a policy whose factory takes it."""
    import inspect

    from .registry import UnknownPolicyError, policy_factory

    kwargs = parse_key_values(args.policy_kwargs, "--policy-kwargs")
    if args.trust_checkpoint:
        try:
            takes = "trust_checkpoint" in inspect.signature(
                policy_factory(args.policy)).parameters
        except (UnknownPolicyError, TypeError, ValueError):
            takes = False
        if not takes:
            raise UsageError(f"--trust-checkpoint applies to policies whose checkpoints can "
                             f"hold code (sb3, lerobot), not {args.policy!r}")
        kwargs["trust_checkpoint"] = True
    return kwargs


def require(module: str, option: str, extra: str) -> None:
    """UsageError naming the extra to install when ``option`` needs a missing module."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise UsageError(f"{option} needs {module}: pip install -e '.[{extra}]' in a clone of "
                         "reactvla-bench")


def cmd_list(args: argparse.Namespace) -> int:
    from .registry import policy_names, suites

    print("environments:")
    for suite in suites():
        for env_id in suite.env_ids():
            print(f"  {env_id:28s} [{suite.name}] {suite.describe(env_id)}")
    print("policies:")
    for name in policy_names():
        print(f"  {name}")
    from .executors import executor_class, executor_names

    print("executors (--executor):")
    for name in executor_names():
        print(f"  {name:10s} {executor_class(name).summary}")
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from .collect import collect
    from .demos import DemoFileMismatch

    env_id = check_env_id(args.env)
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    if args.image_size is not None:
        env_kwargs["image_size"] = args.image_size
    if args.max_steps is not None:
        env_kwargs["max_episode_steps"] = args.max_steps
    try:
        result = collect(env_id, args.episodes, args.out, seed=args.seed,
                         keep_failed=args.keep_failed, env_kwargs=env_kwargs)
    except DemoFileMismatch as error:
        raise UsageError(str(error)) from None
    except (TypeError, ValueError) as error:  # e.g. a bad --env-kwargs value
        raise UsageError(f"cannot build {env_id}: {error}") from None
    held = result.kept - result.new  # recorded by an earlier call: not played again
    print(f"kept {result.kept} of {result.attempted} episodes (seeds {args.seed}.."
          f"{args.seed + result.attempted - 1}) in {result.path}"
          + (f", {held} of them already there" if held else ""))
    return 0 if result.kept == args.episodes else 1


def seconds_or_none(text: str) -> float:
    """``--episode-timeout``: seconds, or ``none`` (0: no limit); RunConfig checks the
    value."""
    if text.strip().lower() == "none":
        return 0.0
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expects seconds or none, got {text!r}") from None


def parse_task_ids(text: str | None) -> tuple[int, ...] | None:
    """``"0,3"`` -> ``(0, 3)``; the suite checks them against the env's tasks."""
    if text is None:
        return None
    try:
        return tuple(int(item) for item in text.split(",") if item.strip())
    except ValueError:
        raise UsageError(f"--task-ids expects comma-separated integers, got {text!r}") from None


# The library's settings (errors.SettingError) and the flags that set them.
FLAGS = {"episodes": "--episodes", "workers": "--workers", "max_steps": "--max-steps",
         "seed": "--seed", "task_ids": "--task-ids", "timing": "--timing",
         "latency_ms": "--latency-ms", "continue_chunk": "--continue-chunk",
         "warmup_calls": "--warmup-calls", "record_episodes": "--record-episodes",
         "executor": "--executor", "latency": "--latency",
         "env_kwargs": "--env-kwargs", "policy_kwargs": "--policy-kwargs",
         "batch_wait_ms": "--batch-wait-ms", "backend": "--backend",
         "episode_timeout": "--episode-timeout", "disturbance": "--disturbance"}


def setting_error(error: SettingError) -> UsageError:
    """The library's error, with the setting named by the flag that sets it."""
    return UsageError(f"{FLAGS.get(error.setting, error.setting)} {error.problem}")


def config_from(args: argparse.Namespace, env_id: str, timing) -> RunConfig:
    """The ``RunConfig`` of ``run``'s options (``sweep`` takes them too) with ``timing``."""
    from .evaluate import RunConfig

    try:
        return RunConfig(
            policy=args.policy, env_id=env_id, out=args.out, checkpoint=args.checkpoint,
            episodes=args.episodes, seed=args.seed, task_ids=parse_task_ids(args.task_ids),
            workers=args.workers, device=args.device, max_steps=args.max_steps, timing=timing,
            env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs"),
            policy_kwargs=policy_kwargs_of(args),
            video_dir=args.video, rerun_dir=args.record_rerun,
            record_episodes=args.record_episodes, retry_errors=args.retry_errors,
            shared_policy=args.shared_policy, batch_wait_ms=args.batch_wait_ms,
            batch_episodes=args.batch_episodes, backend=args.backend, ray_address=args.ray_address,
            replay_stale=args.replay_stale, episode_timeout=args.episode_timeout,
            disturbance=args.disturbance,
        )
    except SettingError as error:
        raise setting_error(error) from None


def check_run_args(args: argparse.Namespace) -> str:
    """The checks of ``run``'s options that need no config; the env id."""
    from .registry import UnknownPolicyError, policy_factory

    env_id = check_env_id(args.env)
    try:
        policy_factory(args.policy)
    except UnknownPolicyError as error:
        raise UsageError(str(error)) from None
    if args.checkpoint is not None and not Path(args.checkpoint).exists():
        raise UsageError(f"checkpoint {args.checkpoint!r} does not exist")
    if args.video:
        require("imageio_ffmpeg", "--video", "video")
    if args.record_rerun:
        require("rerun", "--record-rerun", "rerun")
    return env_id


def make_timing(**settings):
    from .harness import Timing

    try:
        return Timing(**settings)
    except SettingError as error:
        raise setting_error(error) from None


def play_with_progress(config, label: str = ""):
    """``evaluate(config)`` with a progress bar and the notes of a resumed run; the report.
    UsageError for a run that cannot be set up."""
    from tqdm import tqdm

    from .evaluate import PlanStatus, SetupError, evaluate
    from .results import ResultsFileError

    bars: list[tqdm] = []  # made once env and policy are built, so setup errors print alone
    rewards: list[float] = []
    successes: list[int] = []

    def on_plan(status: PlanStatus) -> None:
        if status.stale:
            print(f"note: {status.stale} of the {status.total} planned episodes are in "
                  f"{config.out} from another version ({status.stale_versions}); they count "
                  "as done (--replay-stale plays them again)", file=sys.stderr)
        if status.retried:
            print(f"retrying {status.retried} episodes whose rows hold an error",
                  file=sys.stderr)
        bars.append(tqdm(total=status.total, initial=status.done, unit="ep",
                         desc=f"{config.policy} on {config.env_id}{label}"))

    def on_row(row: dict) -> None:
        bar = bars[-1]
        rewards.append(float(row["cumulative_reward"]))
        successes.append(int(row["success"]))
        bar.update(1)
        bar.set_postfix(reward=f"{sum(rewards) / len(rewards):.1f}",
                        success=f"{sum(successes) / len(successes):.0%}")

    previous = signal.signal(signal.SIGTERM, _interrupt)  # a kill stops as Ctrl-C does
    try:
        return evaluate(config, on_row=on_row, on_plan=on_plan)
    except SettingError as error:
        raise setting_error(error) from None
    except (SetupError, ResultsFileError, ValueError) as error:  # e.g. a foreign CSV
        raise UsageError(str(error)) from None
    finally:
        signal.signal(signal.SIGTERM, previous)
        for bar in bars:
            bar.close()


def problems_of(reports) -> list[str]:
    """What a finished run (or sweep) must say on stderr: errors and missing rows."""
    rows = [row for report in reports for row in report.rows]
    errors = [row for report in reports for row in report.errors]
    missing = sum(report.missing for report in reports)
    from .summary import printable

    problems = []
    if errors:
        first = errors[0]  # its message is the policy's, or a server's: one line, no escapes
        problems.append(f"{len(errors)} of {len(rows)} episodes ended in an error "
                        f"(the first, seed {first['seed']}: {printable(first['error'][:300])}); "
                        "--retry-errors plays them again")
    if missing:
        problems.append(f"{missing} planned episodes have no row")
    return problems


def cmd_run(args: argparse.Namespace) -> int:
    import time

    from .summary import aggregate, summary_table

    env_id = check_run_args(args)
    timing = make_timing(mode=args.timing, latency_ms=args.latency_ms,
                         continue_chunk=args.continue_chunk, warmup_calls=args.warmup_calls,
                         executor=args.executor or "", latency=args.latency or "")
    config = config_from(args, env_id, timing)
    started = time.perf_counter()
    report = play_with_progress(config)
    elapsed = time.perf_counter() - started
    rows = report.rows
    print(summary_table(aggregate(rows)))
    if report.tasks > 1:
        done = [int(row["success"]) for row in rows]
        print(f"{env_id}: {report.tasks} tasks, {len(done)} episodes, success "
              f"{sum(done) / max(len(done), 1):.1%}")
        per_task: dict[str, list[int]] = {}
        for row in rows:
            per_task.setdefault(row["task_id"], []).append(int(row["success"]))
        print("success per task: " + ", ".join(
            f"{task}: {sum(v)}/{len(v)}" for task, v in sorted(
                per_task.items(), key=lambda item: int(item[0] or 0))))
    already = len(rows) - report.played
    episodes = "episode" if report.played == 1 else "episodes"
    print(f"{report.played} {episodes} played in {elapsed:.1f} s of wall clock with {args.workers} "
          f"worker(s){f', {already} already in the file' if already else ''}; "
          f"results: {args.out}")
    if report.interrupted:
        print("interrupted: every finished episode is saved; run again to resume",
              file=sys.stderr)
        return 130
    problems = problems_of([report])
    for problem in problems:
        print(f"reactvla-bench: {problem}", file=sys.stderr)
    return EXIT_INCOMPLETE if problems else 0


def parse_points(text: str | None, option: str, whole: bool = False) -> list[float]:
    """``"0,20,50"`` -> ``[0.0, 20.0, 50.0]``; each a number >= 0 (whole for steps)."""
    if text is None:
        return []
    points = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        try:
            value = float(item)
        except ValueError:
            raise UsageError(f"{option} expects comma-separated numbers, got {item!r}") from None
        if not value >= 0 or value == float("inf") or (whole and value != int(value)):
            kind = "whole numbers" if whole else "numbers"
            raise UsageError(f"{option} expects {kind} >= 0, got {item}")
        points.append(value)
    if not points:
        raise UsageError(f"{option} names no point")
    return points


def sweep_points(args: argparse.Namespace) -> list[str]:
    """The latency specs of a sweep, in the order given: --latency-ms, --delay-steps, then
    --latency."""
    points = [f"ms:{value:g}" for value in parse_points(args.latency_ms, "--latency-ms")]
    points += [f"steps:{int(value)}" for value in
               parse_points(args.delay_steps, "--delay-steps", whole=True)]
    points += list(args.latency or [])
    if not points:
        raise UsageError("a sweep needs latency points: --latency-ms 0,20,50 and/or "
                         "--delay-steps 0,1,2 (or --latency SPEC ...)")
    if len(set(points)) < len(points):
        raise UsageError(f"the sweep names a latency point twice: {', '.join(points)}")
    return points


HORIZON_WORDS = ("d", "H/2", "H-d", "all")


def parse_horizons(text: str | None, chunk_horizon: int | None) -> list[str | int]:
    """``--execute-horizon``: whole numbers >= 1 and the words d (max(1, d)), H/2, H-d (the
    cadence of version 1) and all (every s from max(1, d) to H - d); one line for any
    other, or for a word naming H without --chunk-horizon."""
    if text is None:
        return []
    values: list[str | int] = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        if item in HORIZON_WORDS:
            if item != "d" and chunk_horizon is None:
                raise UsageError(f"--execute-horizon {item} needs --chunk-horizon H (the "
                                 "actions the policy returns per call)")
            values.append(item)
        elif item.isdigit() and int(item) >= 1:
            values.append(int(item))
        else:
            raise UsageError(f"--execute-horizon takes whole numbers >= 1, d, H/2, H-d or "
                             f"all, got {item!r}")
    if not values:
        raise UsageError("--execute-horizon names no horizon")
    return values


def horizon_cells(horizons: list[str | int], d: int, h: int | None
                  ) -> list[tuple[str | None, int | None]]:
    """The (s option of the spec, s as it resolves at delay d) of each horizon; the s
    option None is version 1's cadence (H - d)."""
    cells: list[tuple[str | None, int | None]] = []
    for value in horizons:
        if value == "d":
            cells.append(("d", max(1, d)))
        elif value == "H/2":
            cells.append((str(h // 2), h // 2))
        elif value == "H-d":
            cells.append((None, h - d))
        elif value == "all":
            cells += [(str(s), s) for s in range(max(1, d), h - d + 1)]
        else:
            cells.append((str(value), int(value)))
    return list(dict.fromkeys(cells))


def takes_horizon(executor: str) -> bool:
    """Whether the executor of ``executor`` (a spec) takes the execution horizon s."""
    import inspect

    from .executors import executor_class

    name = executor.partition(":")[0]
    try:
        cls = executor_class(name)
    except SettingError as error:
        raise setting_error(error) from None
    return "s" in inspect.signature(cls.__init__).parameters


def delay_of(point: str) -> int | None:
    kind, _, value = point.partition(":")
    return int(value) if kind == "steps" else None


def cmd_sweep(args: argparse.Namespace) -> int:
    """Every executor at every latency point, on the same seeds; one CSV, resumable."""
    import time

    from .summary import aggregate, summary_table

    env_id = check_run_args(args)
    points = sweep_points(args)
    horizons = parse_horizons(args.execute_horizon, args.chunk_horizon)
    if horizons and any(delay_of(point) is None for point in points):
        raise UsageError("--execute-horizon needs its delays in control steps: give the "
                         "points with --delay-steps")
    runs, infeasible = [], []
    for executor in args.executor:
        spec_points = [""] if executor.partition(":")[0] == "sync" else points
        for point in spec_points:
            specs: list[str] = [executor]
            if horizons and point and takes_horizon(executor):
                if ",s=" in executor or ":s=" in executor:
                    raise UsageError(f"{executor} names s itself; leave it out with "
                                     "--execute-horizon")
                d, h = delay_of(point), args.chunk_horizon
                specs = []
                for option, s in horizon_cells(horizons, d, h):
                    spec = executor if option is None else (
                        f"{executor}{',' if ':' in executor else ':'}s={option}")
                    if h is not None and s is not None and (d > s or d > h - s):
                        infeasible.append(f"{spec} at {point}")
                        if not args.play_infeasible:
                            continue
                    specs.append(spec)
            for spec in specs:
                timing = make_timing(executor=spec, latency=point,
                                     warmup_calls=args.warmup_calls)
                runs.append((timing, config_from(args, env_id, timing)))
    if infeasible:
        print(f"infeasible (d > s or d > H - s, H = {args.chunk_horizon}): "
              f"{'played' if args.play_infeasible else 'skipped'}: {'; '.join(infeasible)}",
              file=sys.stderr)
    if args.workers > 1 and any(not t.latency_model or not t.latency_model.deterministic
                                for t, _ in runs if t.simulated):
        print("note: measured latencies depend on the machine and its load: such points "
              "are not reproducible (ms:, steps: and profile: points are)", file=sys.stderr)
    started = time.perf_counter()
    reports = []
    for timing, config in runs:
        label = f" [{timing.executor}" + (f", {timing.latency}]" if timing.latency else "]")
        report = play_with_progress(config, label)
        reports.append(report)
        if report.interrupted:
            print("interrupted: every finished episode is saved; run again to resume",
                  file=sys.stderr)
            return 130
    elapsed = time.perf_counter() - started
    rows = [row for report in reports for row in report.rows]
    print(summary_table(aggregate(rows)))
    played = sum(report.played for report in reports)
    print(f"{len(runs)} points ({len(args.executor)} executor(s) x {len(points)} latencies), "
          f"{played} episodes played in {elapsed:.1f} s with {args.workers} worker(s), "
          f"{len(rows) - played} already in the file; results: {args.out}")
    problems = problems_of(reports)
    for problem in problems:
        print(f"reactvla-bench: {problem}", file=sys.stderr)
    return EXIT_INCOMPLETE if problems else 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def read_results(paths: Sequence[str]) -> list:
    """The newest row of each episode in the result files, or one line naming the problem."""
    from . import leaderboard

    for path in paths:
        if not Path(path).is_file():
            raise UsageError(f"result file {path!r} does not exist")
    try:
        return leaderboard.read(paths)
    except ValueError as error:  # results.ResultsFileError: one line naming the file
        raise UsageError(str(error)) from None


def emit(text: str, out: str | None) -> None:
    """``text`` to the file ``out`` (its folder made), or to standard output."""
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        print(f"wrote {out}")
    else:
        print(text, end="")


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from . import leaderboard
    from .summary import aggregate

    rows = read_results(args.results)
    aggregates = aggregate(rows, pool_seeds=args.pool_seeds)
    if not aggregates:
        raise UsageError("the result files hold no episodes")
    if args.plot:
        require("matplotlib", "--plot", "plot")
    if args.out and Path(args.out).suffix.lower() in (".png", ".pdf", ".svg", ".jpg"):
        raise UsageError(f"--out writes the table ({', '.join(leaderboard.FORMATS)}); "
                         f"for a figure give --plot {args.out}")
    if args.table in ("reactivity", "reactivity-cells"):  # over latency, paired by seed
        from . import reactivity

        try:
            tables = [reactivity.reactivity_table(rows, args.reference_executor, args.metric)
                      if args.table == "reactivity" else
                      reactivity.reactivity_cells(rows, args.reference_executor)]
        except ValueError as error:
            raise UsageError(str(error)) from None
        tables = [leaderboard.training_notes(table, aggregates, by_checkpoint=True)
                  for table in tables]
        draw, page_plot = reactivity.plot, lambda: _plot_or_none(reactivity.plot_png, rows)
    else:
        tables = leaderboard.tables_for(aggregates, args.table)
        draw, page_plot = leaderboard.plot, lambda: _plot_or_none(leaderboard.plot_png,
                                                                  aggregates)
    if args.format == "html":  # a page: the tables, the plot inlined, the provenance
        text = leaderboard.html_page(
            tables, title="Leaderboard: " + ", ".join(Path(p).stem for p in args.results),
            plot=page_plot(),
            provenance=leaderboard.provenance_lines(rows, args.results))
    else:
        text = leaderboard.render(tables, args.format, intervals=args.intervals)
    emit(text, args.out)
    if args.plot:
        try:
            draw(aggregates if draw is leaderboard.plot else rows, args.plot)
        except ValueError as error:
            raise UsageError(str(error)) from None
        print(f"wrote {args.plot}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from . import compare

    require("scipy", "compare", "stats")
    rows = read_results(args.results)
    try:
        a, b = compare.Selector.parse(args.a), compare.Selector.parse(args.b)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if args.a_kwargs is not None:
        a = dataclasses.replace(a, kwargs=parse_key_values(args.a_kwargs, "--a-kwargs"))
    if args.b_kwargs is not None:
        b = dataclasses.replace(b, kwargs=parse_key_values(args.b_kwargs, "--b-kwargs"))
    for selector in (a, b):
        if not any(selector.matches(row) for row in rows):
            policies = sorted({row["policy"] for row in rows})
            raise UsageError(f"no rows of {selector} in the files (policies there: "
                             f"{', '.join(policies)})")
    if args.resamples < 100:
        raise UsageError(f"--resamples must be at least 100, got {args.resamples}")
    compare.RESAMPLES = args.resamples
    try:
        text = compare.report(rows, a, b, args.env, args.seed)
    except ValueError as error:
        raise UsageError(str(error)) from None
    emit(text, args.out)
    return 0


def _plot_or_none(plot_png, data) -> bytes | None:
    """The page's plot, where matplotlib is installed and there is something to plot."""
    try:
        return plot_png(data)
    except ImportError:
        print("note: the page has no plot: pip install -e '.[plot]' for one", file=sys.stderr)
    except ValueError:  # no latency anywhere: nothing to plot
        pass
    return None


def cmd_serve(args: argparse.Namespace) -> int:
    import ipaddress
    import os

    from .build import policy_from
    from .errors import SetupError
    from .registry import UnknownPolicyError, policy_factory
    from .serving.wire import DEFAULT_MAX_FRAME_BYTES

    try:
        policy_factory(args.policy)
    except UnknownPolicyError as error:
        raise UsageError(str(error)) from None
    if args.policy == "remote":
        raise UsageError("the remote policy is a client; serve the policy itself")
    if args.checkpoint is not None and not Path(args.checkpoint).exists():
        raise UsageError(f"checkpoint {args.checkpoint!r} does not exist")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be in 0..65535, got {args.port}")
    if args.max_clients < 1:
        raise UsageError(f"--max-clients must be at least 1, got {args.max_clients}")
    if args.max_batch < 1:
        raise UsageError(f"--max-batch must be at least 1, got {args.max_batch}")
    if not args.max_wait_ms >= 0:
        raise UsageError(f"--max-wait-ms must not be negative, got {args.max_wait_ms}")
    limit = DEFAULT_MAX_FRAME_BYTES if args.max_frame_mb is None else int(
        args.max_frame_mb * 1024 * 1024)
    if limit < 1024:
        raise UsageError(f"--max-frame-mb must be at least 0.001, got {args.max_frame_mb}")
    if not args.idle_timeout_s > 0:
        raise UsageError(f"--idle-timeout-s must be positive, got {args.idle_timeout_s}")
    kwargs = policy_kwargs_of(args)
    token = args.token
    if args.token_file is not None:
        if token is not None:
            raise UsageError("give the token once: --token or --token-file")
        try:
            token = Path(args.token_file).read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as error:
            raise UsageError(f"cannot read --token-file {args.token_file}: "
                             f"{getattr(error, 'strerror', None) or error}") from None
        if not token:
            raise UsageError(f"--token-file {args.token_file} is empty")
    token = token or os.environ.get("REACTVLA_BENCH_TOKEN") or None
    try:
        loopback = ipaddress.ip_address(args.host).is_loopback
    except ValueError:
        loopback = args.host == "localhost"
    if not loopback and not token:
        if not args.allow_no_token:
            raise UsageError(f"serving on {args.host} without a token would let anyone who "
                             "can reach the port use the policy: give --token-file FILE (or "
                             "$REACTVLA_BENCH_TOKEN), or --allow-no-token")
        print(f"reactvla-bench: warning: serving on {args.host} without a token: anyone who "
              "can reach this port can use the policy", file=sys.stderr)
    from .serving.server import PolicyServer, bound_allocator_arenas

    bound_allocator_arenas()

    def build():
        return policy_from(args.policy, args.checkpoint, kwargs, args.device)

    try:
        server = PolicyServer(build, args.policy, host=args.host, port=args.port, token=token,
                              max_clients=args.max_clients, max_frame_bytes=limit,
                              max_batch=args.max_batch, max_wait_ms=args.max_wait_ms,
                              ragged=args.ragged, idle_timeout_s=args.idle_timeout_s)
    except SetupError as error:
        raise UsageError(str(error)) from None
    except OSError as error:
        raise UsageError(f"cannot listen on {args.host}:{args.port}: "
                         f"{error.strerror or error}") from None
    batching = (f"; batches of up to {args.max_batch}, waiting up to {args.max_wait_ms:g} ms"
                f"{', ragged' if args.ragged else ''}" if args.max_batch > 1 else "")
    print(f"serving {args.policy} on {server.url} (max {args.max_clients} client(s)"
          f"{batching}; Ctrl-C stops)", flush=True)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        server.shutdown()
        print("server stopped", file=sys.stderr)
    except RuntimeError as error:
        print(f"reactvla-bench: error: {error}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


class HelpFormatter(argparse.HelpFormatter):
    """Shows each option's default, where it has one and its help does not say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.option_strings and action.default not in (None, False, argparse.SUPPRESS) \
                and "default" not in text:
            text += " (default: %(default)s)"
        return text


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit status 2), like every other; and
    ``--help`` shows the defaults."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


TRAINERS = {name: f"reactvla_bench.policies.{name}.training:train"
            for name in ("reactvla", "act", "diffusion")}


def cmd_train_sb3(args: argparse.Namespace) -> int:
    if args.data:
        raise UsageError("sb3 trains by interacting with --env, not on --data")
    if args.env is None:
        raise UsageError("training sb3 needs --env ID")
    env_id = check_env_id(args.env)
    if args.steps < 1:
        raise UsageError(f"--steps must be at least 1, got {args.steps}")
    require("stable_baselines3", "--policy sb3", "sb3")
    from .policies.sb3.training import train

    kwargs = parse_key_values(args.policy_kwargs, "--policy-kwargs")
    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs")
    try:
        result = train(env_id, args.out, args.steps, seed=args.seed, device=args.device,
                       env_kwargs=env_kwargs, **kwargs)
    except (ValueError, TypeError, ImportError) as error:
        raise UsageError(f"cannot train: {error}") from None
    print(f"trained {result.steps} steps in {result.seconds:.0f} s; checkpoint: "
          f"{result.checkpoint}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import importlib
    import time

    if args.policy == "sb3":
        return cmd_train_sb3(args)
    if args.policy not in TRAINERS:
        raise UsageError(f"no trainer for policy {args.policy!r}{closest(args.policy, TRAINERS)}"
                         f"; trainable: {', '.join(TRAINERS)}")
    if not args.data:
        raise UsageError(f"training {args.policy} needs --data FILE.hdf5 ...")
    if args.env is not None or args.policy_kwargs:
        raise UsageError("--env and --policy-kwargs are for sb3; imitation trainers take "
                         "--data and --config-kwargs")
    for path in [*args.data, *(args.val_data or [])]:
        if not Path(path).is_file():
            raise UsageError(f"demonstration file {path!r} does not exist")
    if args.val_data and set(map(str, args.val_data)) & set(map(str, args.data)):
        raise UsageError("--val-data must not be one of the --data files")
    if args.steps < 1:
        raise UsageError(f"--steps must be at least 1, got {args.steps}")
    if args.stop_at is not None and not 0 < args.stop_at <= args.steps:
        raise UsageError(f"--stop-at must be between 1 and --steps ({args.steps}), got "
                         f"{args.stop_at}")
    module, _, function = TRAINERS[args.policy].partition(":")
    try:
        train = getattr(importlib.import_module(module), function)
    except ImportError as error:
        raise UsageError(f"training {args.policy} needs {error.name}: "
                         "pip install -e '.[policies]' in a clone of reactvla-bench") from None
    overrides = parse_key_values(args.config_kwargs, "--config-kwargs")
    started = time.perf_counter()
    try:
        result = train(args.data, args.out, config_name=args.config, steps=args.steps,
                       batch_size=args.batch_size, device=args.device, resume=args.resume,
                       seed=args.seed, checkpoint_every=args.checkpoint_every,
                       val_data=args.val_data, snapshots=args.snapshots,
                       **({} if args.stop_at is None else {"stop_at": args.stop_at}),
                       **overrides)
    except (ValueError, TypeError, KeyError) as error:
        raise UsageError(f"cannot train: {error}") from None
    print(f"trained {result.steps} steps in {time.perf_counter() - started:.0f} s "
          f"(final loss {result.final_loss:.4f}); checkpoint: {result.checkpoint}")
    if result.best_validation is not None:
        step, loss = result.best_validation
        print(f"lowest validation loss {loss:.4f} at step {step} "
              f"(every checkpoint's: {Path(result.checkpoint) / 'training' / 'log.csv'})")
    return 0


def add_run_options(run: argparse.ArgumentParser) -> None:
    """The options ``run`` and ``sweep`` share."""
    run.add_argument("--policy", required=True, help="registered name or module:factory")
    run.add_argument("--env", required=True, help="environment id")
    run.add_argument("--checkpoint", default=None, help="path the policy loads from")
    run.add_argument("--episodes", type=int, default=None,
                     help="episodes per task (default: the suite's, e.g. RoboIMI "
                          f"{DEFAULT_EPISODES}, or its protocol's)")
    run.add_argument("--seed", type=int, default=None,
                     help="the first episode's seed (default: the suite's; episode i uses "
                          "SEED + i unless the suite's protocol says otherwise)")
    run.add_argument("--task-ids", default=None, metavar="I,J",
                     help="envs of several tasks: the tasks to run (default: all)")
    run.add_argument("--workers", type=int, default=1, help="parallel processes")
    run.add_argument("--backend", choices=["local", "ray"], default="local",
                     help="local: --workers processes on this machine; ray: --workers Ray "
                          "actors, one env each, on the cluster of --ray-address")
    run.add_argument("--ray-address", default=None, metavar="ADDR",
                     help="--backend ray: the cluster to join (default: start one on this "
                          "machine, on loopback)")
    run.add_argument("--shared-policy", action="store_true",
                     help="load the policy once, on --device, behind a batching server in "
                          "this process that every worker's requests share (one forward "
                          "pass for up to --workers of them)")
    run.add_argument("--batch-wait-ms", type=float, default=10.0,
                     help="--shared-policy: how long a request waits for others to join its "
                          "batch (it goes sooner once every worker has asked)")
    run.add_argument("--batch-episodes", type=int, default=1, metavar="N",
                     help="episodes each worker plays at once, their policy calls that come "
                          "together answered by one forward pass (a learned policy; rows as "
                          "those of --policy-kwargs batch_rows=N; fixed delays or sync "
                          "timing only)")
    run.add_argument("--out", default="results.csv", help="result CSV (resumed if present)")
    run.add_argument("--device", default="cpu", help="device for the policy (cpu, cuda, ...)")
    run.add_argument("--max-steps", type=int, default=None,
                     help="episode length in control steps (default: the env's horizon)")
    run.add_argument("--disturbance", default=None, metavar="SPEC",
                     help="a seeded disturbance per episode, drawn from its seed alone (the "
                          "same for every executor and latency): none, KIND or "
                          "KIND:quantity=lo..hi,... within the env's ranges (reactvla-bench "
                          "list shows each env's kinds; default: the env's own, if any)")
    run.add_argument("--episode-timeout", type=seconds_or_none, default=None,
                     metavar="SECONDS",
                     help="wall-clock limit of one episode: one still running then (a policy "
                          "or env that hangs) has its worker stopped and becomes an error "
                          "row (default: 1 s a control step of the step limit, at least "
                          "300; 0 or none: no limit)")
    run.add_argument("--warmup-calls", type=int, default=3,
                     help="inference calls per episode left out of the latency statistics")
    run.add_argument("--video", metavar="DIR", default=None, help="write an MP4 per episode")
    run.add_argument("--record-rerun", metavar="DIR", default=None,
                     help="write a rerun .rrd per episode")
    run.add_argument("--record-episodes", type=int, default=None, metavar="K",
                     help="record only the first K episodes")
    run.add_argument("--trust-checkpoint", action="store_true",
                     help="let the checkpoint run code where its format can (SB3 pickles, "
                          "LeRobot processor classes); recorded in the row's policy_kwargs")
    run.add_argument("--retry-errors", action="store_true",
                     help="play again the episodes whose rows hold an error (the new row "
                          "supersedes the old one; the file stays append-only)")
    run.add_argument("--replay-stale", action="store_true",
                     help="play again the episodes written by another package version, git "
                          "commit or MuJoCo version")
    run.add_argument("--env-kwargs", nargs="*", metavar="KEY=VALUE", help="gym.make arguments")
    run.add_argument("--policy-kwargs", nargs="*", metavar="KEY=VALUE",
                     help="policy overrides")


def build_parser() -> argparse.ArgumentParser:
    from .executors import executor_names
    from .leaderboard import table_names

    parser = Parser(
        prog="reactvla-bench",
        description="Benchmark and evaluation harness for reactive manipulation policies.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    listing = commands.add_parser("list", help="list the registered environments")
    listing.set_defaults(func=cmd_list)

    record = commands.add_parser("collect", help="record scripted-expert demonstrations to HDF5")
    record.add_argument("--env", required=True, help="environment id, e.g. RoboIMI-Transfer-v0")
    record.add_argument("--episodes", type=int, default=50, help="demonstrations to keep")
    record.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    record.add_argument("--out", required=True, help="HDF5 file (appended to if it exists)")
    record.add_argument("--keep-failed", action="store_true",
                        help="keep unsuccessful episodes too (marked success=False)")
    record.add_argument("--image-size", type=int, default=None, help="camera frame size")
    record.add_argument("--max-steps", type=int, default=None,
                        help="episode length in control steps (default: the env's horizon)")
    record.add_argument("--env-kwargs", nargs="*", metavar="KEY=VALUE",
                        help="extra gym.make arguments, e.g. render_quality=high")
    record.set_defaults(func=cmd_collect)

    run = commands.add_parser("run", help="evaluate a policy on an env for N seeded episodes")
    add_run_options(run)
    run.add_argument("--timing", choices=["sync", "simulated"], default="sync",
                     help="sync: the simulation waits for the policy; simulated: it does not "
                          "(the hold executor, unless --executor names another)")
    run.add_argument("--executor", default=None, metavar="SPEC",
                     help=f"how chunks become commands while the policy thinks: "
                          f"{', '.join(executor_names())}; options as "
                          "NAME:key=value,key=value (default: sync, or hold with --timing "
                          "simulated)")
    run.add_argument("--latency", default=None, metavar="SPEC",
                     help="simulated timing's latency model: ms:50, steps:2, measured, "
                          "scale:2, profile:p50=12,p95=20 or profile:RESULTS.csv "
                          "(default: measured)")
    run.add_argument("--latency-ms", type=float, default=None,
                     help="simulated timing: a fixed latency (the same as --latency ms:X)")
    run.add_argument("--continue-chunk", action="store_true",
                     help="simulated timing: keep executing the previous chunk while "
                          "inferring, the new one from its first action (the same as "
                          "--executor continue; --executor async starts it at the action "
                          "meant for the step it arrives at)")
    run.set_defaults(func=cmd_run)

    sweep = commands.add_parser(
        "sweep", help="score against latency: run's episodes at every latency point and "
                      "executor, on the same seeds, into one CSV")
    add_run_options(sweep)
    sweep.add_argument("--latency-ms", default=None, metavar="L,L",
                       help="fixed latencies in ms, e.g. 0,20,50,100,200,400")
    sweep.add_argument("--delay-steps", default=None, metavar="D,D",
                       help="fixed delays in control steps, e.g. 0,1,2,4,8")
    sweep.add_argument("--latency", nargs="+", default=None, metavar="SPEC",
                       help="further latency models as points (profile:..., scale:2)")
    sweep.add_argument("--executor", nargs="+", default=["hold"], metavar="SPEC",
                       help=f"executors to sweep ({', '.join(executor_names())}; sync runs "
                            "once, at no latency)")
    sweep.add_argument("--execute-horizon", default=None, metavar="S,S",
                       help="execution horizons for the executors that take s (hold, "
                            "async, rtc, hard...): whole numbers, d (max(1, d)), H/2, H-d "
                            "(version 1's cadence) or all (max(1, d)..H - d); needs "
                            "--delay-steps points")
    sweep.add_argument("--chunk-horizon", type=int, default=None, metavar="H",
                       help="the actions the policy returns per call (H), for H/2, H-d, "
                            "all and the feasibility of a cell; set the policy's own (for "
                            "example --policy-kwargs n_action_steps=16) to match")
    sweep.add_argument("--play-infeasible", action="store_true",
                       help="also play the cells with d > s or d > H - s (their rows count "
                            "infeasible_calls); by default they are skipped and listed")
    sweep.set_defaults(func=cmd_sweep)

    fit = commands.add_parser("train", help="train a policy on demonstrations, or an SB3 "
                                            "agent on an env")
    fit.add_argument("--policy", required=True,
                     help="policy to train (reactvla, act, diffusion; sb3)")
    fit.add_argument("--data", nargs="+", default=None, help="demonstration HDF5 file(s)")
    fit.add_argument("--env", default=None, help="sb3: the env to learn on")
    fit.add_argument("--policy-kwargs", nargs="*", metavar="KEY=VALUE",
                     help="sb3: algo=SAC, n_envs=2 and the algorithm's own arguments")
    fit.add_argument("--env-kwargs", nargs="*", metavar="KEY=VALUE",
                     help="sb3: gym.make arguments")
    fit.add_argument("--out", required=True, help="checkpoint folder")
    fit.add_argument("--config", default="small", help="named configuration: small, paper, tiny "
                                                      "(and state for reactvla)")
    fit.add_argument("--steps", type=int, default=5000, help="optimiser steps in total")
    fit.add_argument("--stop-at", type=int, default=None, metavar="N",
                     help="stop (and save) at step N of the --steps schedule; --resume with "
                          "the same --steps goes on from there")
    fit.add_argument("--batch-size", type=int, default=None, help="default: the config's")
    fit.add_argument("--device", default="cpu")
    fit.add_argument("--seed", type=int, default=0)
    fit.add_argument("--checkpoint-every", type=int, default=1000,
                     help="steps between checkpoints (and validation losses)")
    fit.add_argument("--val-data", nargs="+", default=None, metavar="FILE.hdf5",
                     help="validation demonstrations (other seeds than --data): their loss "
                          "at every checkpoint goes to OUT/training/log.csv")
    fit.add_argument("--snapshots", action="store_true",
                     help="keep every checkpoint under OUT/snapshots/step_N, for selection")
    fit.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    fit.add_argument("--config-kwargs", nargs="*", metavar="KEY=VALUE",
                     help="overrides of the named configuration, e.g. n_blocks=2")
    fit.set_defaults(func=cmd_train)

    server = commands.add_parser("serve", help="serve a policy over a websocket for "
                                               "`run --policy remote`")
    server.add_argument("--policy", required=True, help="registered name or module:factory")
    server.add_argument("--checkpoint", default=None, help="path the policy loads from")
    server.add_argument("--policy-kwargs", nargs="*", metavar="KEY=VALUE",
                        help="policy overrides")
    server.add_argument("--device", default="cpu", help="device for the policy")
    server.add_argument("--trust-checkpoint", action="store_true",
                        help="let the checkpoint run code where its format can (SB3 pickles, "
                             "LeRobot processor classes)")
    server.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default: loopback only)")
    server.add_argument("--port", type=int, default=8765, help="port (0: any free one)")
    server.add_argument("--token", default=None,
                        help="shared secret clients must send (visible in ps: prefer "
                             "--token-file or $REACTVLA_BENCH_TOKEN)")
    server.add_argument("--token-file", default=None, metavar="FILE",
                        help="read the shared secret from FILE")
    server.add_argument("--allow-no-token", action="store_true",
                        help="serve a non-loopback address without a token")
    server.add_argument("--max-clients", type=int, default=1,
                        help="clients served at once, each with its own policy instance "
                             "(with --max-batch: its own session of one loaded policy)")
    server.add_argument("--max-batch", type=int, default=1,
                        help="infer requests of different clients answered in one forward "
                             "pass, at most (default 1: each alone)")
    server.add_argument("--max-wait-ms", type=float, default=10.0,
                        help="with --max-batch: how long the oldest request waits for the "
                             "batch to fill (it goes sooner once every client has asked)")
    server.add_argument("--ragged", action="store_true",
                        help="with --max-batch: pass only the requests gathered, not padded to "
                             "--max-batch rows (less work with few clients; a reply then "
                             "equals the request alone to rounding, not bit for bit)")
    server.add_argument("--max-frame-mb", type=float, default=None,
                        help="largest frame answered (default 32 MiB)")
    server.add_argument("--idle-timeout-s", type=float, default=300.0,
                        help="close a client that sends nothing for this long (inf: never), "
                             "freeing its slot; a remote client between episodes connects "
                             "again")
    server.set_defaults(func=cmd_serve)

    board = commands.add_parser("leaderboard", help="tables and plots from result CSVs")
    board.add_argument("results", nargs="+", help="result CSVs of reactvla-bench run")
    board.add_argument("--format", choices=["md", "latex", "html", "csv"], default="md",
                       help="html: a self-contained page with sortable columns, intervals, "
                            "the plot and the provenance")
    board.add_argument("--table", choices=table_names(), default="auto",
                       help="layout: a suite's table, runs (every result), terms (steps "
                            "each reward term was on), or auto (by the envs in the results)")
    board.add_argument("--reference-executor", default="async", metavar="NAME",
                       help="reactivity tables: the executor the others are compared with "
                            "(at the same execution horizon; default async)")
    board.add_argument("--metric", choices=("auto", "success", "return"), default="auto",
                       help="reactivity table: the score (auto: the suite's headline)")
    board.add_argument("--out", default=None, help="output file (default: standard output)")
    board.add_argument("--plot", default=None, metavar="FILE.png",
                       help="also plot success or reward against latency")
    board.add_argument("--pool-seeds", action="store_true",
                       help="one entry per training run family: checkpoints named RUN-sN "
                            "(and their snapshots) pool over their seeds")
    board.add_argument("--intervals", action="store_true",
                       help="md: each estimate's 95%% interval after it, as [low, high]")
    board.set_defaults(func=cmd_leaderboard)

    versus = commands.add_parser(
        "compare", help="paired statistics of two methods evaluated on the same seeds")
    versus.add_argument("results", nargs="+", help="result CSVs holding both methods")
    versus.add_argument("--a", required=True, metavar="POLICY[@GLOB]",
                        help="the first method: a policy, optionally only the checkpoints "
                             "whose path matches GLOB (its training seeds)")
    versus.add_argument("--b", required=True, metavar="POLICY[@GLOB]",
                        help="the second method, likewise")
    versus.add_argument("--a-kwargs", nargs="*", default=None, metavar="KEY=VALUE",
                        help="only A's rows run with exactly these --policy-kwargs (none "
                             "given: its rows without overrides)")
    versus.add_argument("--b-kwargs", nargs="*", default=None, metavar="KEY=VALUE",
                        help="likewise for B")
    versus.add_argument("--env", nargs="+", default=None,
                        help="only these envs (default: every env both played)")
    versus.add_argument("--resamples", type=int, default=10_000,
                        help="bootstrap resamples (default: 10000)")
    versus.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    versus.add_argument("--out", default=None, help="output file (default: standard output)")
    versus.set_defaults(func=cmd_compare)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import os

    # `--policy mymodule:factory` finds mymodule.py in the current folder, as python -m
    # would; appended, so it never shadows an installed package.
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    silence_out_of_date_warnings()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as error:
        print(f"reactvla-bench: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("reactvla-bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
