"""Result CSVs (docs/architecture.md, "The results schema"): one row per finished episode,
never lost.

Each row is written with one ``write`` under an exclusive ``flock``, then flushed and
fsynced, so a run killed at any instant leaves at most a partial last line (dropped when
the file is next opened) and two runs appending to one file never interleave rows.
A run resumes by skipping the episodes whose ``resume_key`` is already in the file.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import os
import platform
import socket
import subprocess
from collections.abc import Iterable, Mapping
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

MEASURED = [
    "env_id", "policy", "checkpoint", "episode", "seed", "cumulative_reward", "max_reward",
    "success", "steps", "steps_to_success", "inference_calls", "latency_ms_mean",
    "latency_ms_p50", "latency_ms_p95", "latency_ms_p99", "env_step_ms_mean", "wall_s",
    "timing_mode", "error",
]
SETTINGS = [
    "latency_ms_fixed",  # simulated mode: the fixed latency, empty when measured
    "continue_chunk",  # simulated mode: the old chunk keeps running during inference
    "steps_during_inference",  # simulated mode: control steps that passed while inferring
    "amortized_latency_ms",  # total inference time / control steps
    "warmup_calls",  # calls left out of the latency statistics (still executed)
    "policy_params",  # parameter count, where the policy reports one
    "checkpoint_digest", "policy_kwargs", "env_kwargs", "max_steps",
    "task_id",  # envs of several tasks: the task's index
    "init_state_id",  # envs of fixed initial states: the one the episode began in
    "protocol",  # suites of several evaluation protocols: the one followed
    "success_at_end",  # info["is_success"] at the episode's last step
    "server_ms_mean",  # a served policy: the server's own compute time per call
    "transport_ms_mean",  # a served policy: end-to-end latency less server time, per call
]
PROVENANCE = [
    "package_version", "git_commit", "mujoco_version", "torch_version", "python_version",
    "device", "host", "finished_at",
]
COLUMNS = MEASURED + SETTINGS + PROVENANCE
# Columns that may differ between two runs of the same episodes (wall-clock measurements).
TIMING_COLUMNS = {
    "latency_ms_mean", "latency_ms_p50", "latency_ms_p95", "latency_ms_p99",
    "env_step_ms_mean", "wall_s", "amortized_latency_ms", "finished_at", "server_ms_mean",
    "transport_ms_mean",
}
# What identifies an episode's result: the same key means the same (deterministic) episode.
RESUME_KEY = ("env_id", "policy", "checkpoint_digest", "seed", "timing_mode",
              "latency_ms_fixed", "continue_chunk", "policy_kwargs", "env_kwargs", "max_steps",
              "task_id", "init_state_id", "protocol")


def resume_key(row: Mapping[str, Any]) -> tuple[str, ...]:
    return tuple(str(row.get(column, "")) for column in RESUME_KEY)


def checkpoint_digest(path: str | None) -> str:
    """First 16 hex digits of the SHA-256 of a checkpoint file or folder ("" for none)."""
    if not path:
        return ""
    root = Path(path)
    files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file.relative_to(root) if root.is_dir() else file.name).encode())
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:16]


def _package_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return ""


@cache
def provenance(device: str) -> dict[str, str]:
    """Versions and machine that produced a result (torch read from metadata, not imported)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here,
                                capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "package_version": _package_version("reactvla-bench"),
        "git_commit": commit,
        "mujoco_version": _package_version("mujoco"),
        "torch_version": _package_version("torch"),
        "python_version": platform.python_version(),
        "device": device,
        "host": socket.gethostname(),
    }


def format_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class ResultsFile:
    """Append-only CSV of episode rows with the ``COLUMNS`` header."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._repair()

    def _repair(self) -> None:
        """Drop a partial last line left by a killed writer; write the header if new."""
        with self._locked("a+b") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            if size == 0:
                handle.write(self._line(COLUMNS).encode())
            else:
                handle.seek(0)
                data = handle.read()
                header = data.split(b"\n", 1)[0] + b"\n"
                if not data.endswith(b"\n"):
                    data = data[: data.rfind(b"\n") + 1]
                    handle.truncate(len(data))
                if header.decode(errors="replace") != self._line(COLUMNS):
                    self._upgrade(handle, data)
            handle.flush()
            os.fsync(handle.fileno())

    def _upgrade(self, handle, data: bytes) -> None:
        """Rewrite a file of an older version (its columns a subset of ours) with this
        version's header, the new columns empty; anything else is refused."""
        reader = csv.reader(io.StringIO(data.decode()))
        old = next(reader)
        if not set(old) <= set(COLUMNS) or "env_id" not in old:
            raise ValueError(f"{self.path} is not a reactvla-bench result file (its header "
                             "has columns this version does not know)")
        lines = [self._line(COLUMNS)]
        for values in reader:
            if len(values) == len(old):
                row = dict(zip(old, values, strict=True))
                lines.append(self._line(row.get(column, "") for column in COLUMNS))
        handle.seek(0)
        handle.truncate()
        handle.write("".join(lines).encode())

    def _locked(self, mode: str):
        handle = open(self.path, mode)
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        return handle  # the lock goes with the file when it is closed

    @staticmethod
    def _line(values: Iterable[str]) -> str:
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(list(values))
        return buffer.getvalue()

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one episode row and make it durable before returning."""
        line = self._line(format_value(row.get(column)) for column in COLUMNS)
        with self._locked("ab") as handle:
            handle.write(line.encode())
            handle.flush()
            os.fsync(handle.fileno())

    def rows(self) -> list[dict[str, str]]:
        return read_rows(self.path)

    def finished_keys(self) -> set[tuple[str, ...]]:
        return {resume_key(row) for row in self.rows()}


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """Every complete row of a result CSV, as strings keyed by column."""
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        return [row for row in reader if None not in row.values() and None not in row]
