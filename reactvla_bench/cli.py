"""The ``reactvla-bench`` command line.

Bad input (an unknown env id, a malformed option) prints one line naming the problem and
exits with status 2; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import sys
from collections.abc import Sequence

import gymnasium as gym

from . import __version__
from .registry import env_ids

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit status 2."""


def closest(name: str, choices: Sequence[str]) -> str:
    """' (did you mean X?)' for the nearest valid name, or ''."""
    match = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.4)
    return f" (did you mean {match[0]!r}?)" if match else ""


def check_env_id(env_id: str) -> str:
    if env_id not in gym.registry:
        known = env_ids()
        raise UsageError(f"unknown env id {env_id!r}{closest(env_id, known)}; "
                         f"registered: {', '.join(known)}")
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
            result[key] = text
    return result


def cmd_list(args: argparse.Namespace) -> int:
    print("environments:")
    for env_id in env_ids():
        spec = gym.spec(env_id)
        print(f"  {env_id:28s} horizon {spec.max_episode_steps} steps, {spec.kwargs}")
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from .collect import collect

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
    except (TypeError, ValueError) as error:  # e.g. a bad --env-kwargs value
        raise UsageError(f"cannot build {env_id}: {error}") from None
    print(f"kept {result.kept} of {result.attempted} episodes (seeds {args.seed}.."
          f"{args.seed + result.attempted - 1}) in {result.path}")
    return 0 if result.kept == args.episodes else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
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
