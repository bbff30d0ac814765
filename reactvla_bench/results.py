"""Result CSVs (docs/architecture.md, "The results schema"): one row per finished episode,
never lost.

Each row is written with one ``write`` under an exclusive ``flock``, then flushed and
fsynced, so a run killed at any instant leaves at most a partial last line (dropped when
the file is next opened) and two runs appending to one file never interleave rows.
A run resumes by skipping the episodes whose ``resume_key`` is already in the file.

A field a policy, server or env controls (an error message) is cut at ``FIELD_CAP``
characters in the row, its whole text appended to a side log beside the file
(``side_log_of``); the reader takes fields of any length (csv's own limit is 131,072
characters), so a file with longer ones, from an older version, still reads. A number that
is not one (NaN, infinity, a success of 7, negative steps) is never written, and refused,
in one line naming the file, line and column, when read.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import platform
import re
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
    "queue_ms_mean",  # a batching server: a call's wait for its batch to form
    "server_batch_mean",  # a batching server: requests per forward pass, over the calls
    "reference",  # 1: the policy is a reference point (hold, random...), not a method
    "executor",  # how chunks became commands (sync, hold, async, ensemble, blend, rtc...)
    "latency_model",  # simulated timing: the latency model (ms:100, steps:2, measured...)
    # simulated timing: the executors' semantics (executors/base.py EXECUTOR_VERSION; 1 for
    # rows written before version 2's stale-action rule, execution horizon and estimate)
    "executor_version",
    "delay_mean", "delay_max",  # simulated timing: the calls' delays, in control steps
    "execute_horizon",  # the mean execution horizon s over the calls, as resolved
    "chunk_horizon",  # H: the longest chunk the policy returned
    "infeasible_calls",  # calls whose chunk could not cover its share (d > H - s)
    "disturbance",  # JSON: the episode's planned disturbance (suites.Episode.disturbance)
    "disturbance_step",  # the control step at which it was applied
]
SCORES = [  # beside the cumulative reward: scores that compare across horizons and tasks
    "normalised_return",  # R / (T r_max): T the step limit, r_max the top per-step reward
    "steps_to_max_reward",  # first step at which the episode's best per-step reward came
    "term_steps",  # JSON: steps each reward term (or each stage) was on
    # execution (motion.py): steps with no command, the chunks executed per second, the
    # executed actions' mean age (steps), the command's jump where its chunk changes, the
    # commanded joints' RMS jerk, and for guided executors the distance to the prefix
    "hold_steps", "hold_fraction", "effective_rate_hz", "action_age_mean",
    "boundary_jump_mean", "boundary_jump_max", "jerk_rms", "prefix_error_mean",
    "reaction_steps",  # control steps from a disturbance until the commands turn to it
    "reacted",  # 1 they did, 0 never in the episode; empty where the suite cannot tell
]
PROVENANCE = [
    "package_version", "git_commit", "mujoco_version", "torch_version", "python_version",
    "device", "host", "finished_at",
    # how far the checkpoint trained and whether its stopping rule says it converged
    # (convergence.checkpoint_training), as its folder said when the episode ran
    "training",
]
COLUMNS = MEASURED + SETTINGS + SCORES + PROVENANCE
# Columns that may differ between two runs of the same episodes (wall-clock measurements).
TIMING_COLUMNS = {
    "latency_ms_mean", "latency_ms_p50", "latency_ms_p95", "latency_ms_p99",
    "env_step_ms_mean", "wall_s", "amortized_latency_ms", "finished_at", "server_ms_mean",
    "transport_ms_mean", "queue_ms_mean",
    "server_batch_mean",  # which requests share a batch depends on their timing
}
# What identifies an episode's result: the same key means the same (deterministic) episode.
RESUME_KEY = ("env_id", "policy", "checkpoint_digest", "seed", "timing_mode",
              "latency_ms_fixed", "continue_chunk", "policy_kwargs", "env_kwargs", "max_steps",
              "task_id", "init_state_id", "protocol", "executor", "latency_model",
              "executor_version", "disturbance")


def legacy_timing(row: Mapping[str, str]) -> tuple[str, str]:
    """The executor and latency model of a row written before those columns existed, as
    its timing columns describe them: sync; simulated, the hold executor at the fixed or
    measured latency, or with continue_chunk the continue executor."""
    if (row.get("timing_mode") or "sync") == "sync":
        return "sync", ""
    fixed = row.get("latency_ms_fixed") or ""
    latency = f"ms:{float(fixed):g}" if fixed else "measured"
    if row.get("continue_chunk") == "1":
        return "continue", latency
    return "hold", latency


def legacy_version(row: Mapping[str, str]) -> str:
    """The executor version of a row written before the column existed: 1 for simulated
    timing (the semantics before the stale-action rule), none for sync, which did not
    change."""
    return "1" if row.get("timing_mode") == "simulated" else ""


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


class ResultsFileError(ValueError):
    """A results file that cannot be read or written: one line naming the file and why."""


# Columns that hold numbers wherever they are not empty; a row with anything else there is
# damaged (read_rows names it). Each kind has its range: the rows of a run never leave it.
WHOLE = {"episode", "seed", "steps", "steps_to_success", "inference_calls",
         "steps_during_inference", "warmup_calls", "policy_params", "max_steps", "task_id",
         "init_state_id", "steps_to_max_reward", "executor_version", "chunk_horizon",
         "infeasible_calls", "disturbance_step", "hold_steps",
         "reaction_steps"}  # whole numbers >= 0
FLAG = {"success", "success_at_end", "reference", "reacted"}  # 0 or 1
# finite, of either sign: rewards, and transport time, a difference of two clocks' readings
SIGNED = {"cumulative_reward", "max_reward", "normalised_return", "transport_ms_mean"}
NON_NEGATIVE = {"latency_ms_mean", "latency_ms_p50", "latency_ms_p95", "latency_ms_p99",
                "env_step_ms_mean", "wall_s", "latency_ms_fixed", "amortized_latency_ms",
                "server_ms_mean", "queue_ms_mean", "server_batch_mean", "delay_mean",
                "delay_max", "execute_horizon", "hold_fraction", "effective_rate_hz",
                "action_age_mean", "boundary_jump_mean", "boundary_jump_max", "jerk_rms",
                "prefix_error_mean"}  # times, sizes, rates, distances
NUMERIC = WHOLE | FLAG | SIGNED | NON_NEGATIVE
REQUIRED = ("env_id", "policy", "seed", "cumulative_reward", "success", "steps")
# Never empty in a row the harness writes; the tables take them as numbers (read_rows'
# ``filled``: a file written by hand may leave them out, and still be resumed or upgraded).
FILLED = ("seed", "success", "steps")
WHOLE_LIMIT = 2**63  # whole numbers fit a signed 64-bit integer, as numpy reads the column
_DIGITS = re.compile(r"[0-9]{1,19}")


def number_problem(column: str, text: str) -> str | None:
    """Why ``text`` cannot be column ``column``'s value (None: it can; any column that is
    not numeric takes any text). Python's float() reads 'nan', 'inf' and a 5,000-digit
    integer (as inf): each is refused here, not averaged."""
    if column in FLAG:
        return None if text in ("0", "1") else "not 0 or 1"
    if column in WHOLE:
        if _DIGITS.fullmatch(text) and int(text) < WHOLE_LIMIT:
            return None
        return "not a whole number >= 0"
    if column in SIGNED or column in NON_NEGATIVE:
        try:
            value = float(text)
        except ValueError:
            return "not a number"
        if not math.isfinite(value):
            return "not a finite number" + (" >= 0" if column in NON_NEGATIVE else "")
        if column in NON_NEGATIVE and value < 0:
            return "not a finite number >= 0"
    return None


def _shown(text: str) -> str:
    """A value for an error line: its first 40 characters, and its length if longer."""
    return repr(text) if len(text) <= 40 else f"{text[:40]!r}... ({len(text):,} characters)"


# A field that is free text cut to this many characters in the row (a traceback's worth;
# far below csv's default field limit of 131,072), the whole kept in the side log.
FIELD_CAP = 4096
# The side log keeps this much of one field: a served policy's error reply can be a whole
# 32 MiB frame (serving.wire.DEFAULT_MAX_FRAME_BYTES), in every episode.
SIDE_LOG_CAP = 1 << 20
SIDE_LOG_SUFFIX = ".full.jsonl"


def side_log_of(path: str | Path) -> Path:
    """Where the whole text of a results file's cut fields goes: ``results.csv`` ->
    ``results.full.jsonl``, one JSON object a line."""
    path = Path(path)
    return path.with_name(path.stem + SIDE_LOG_SUFFIX)


def csv_line(values: Iterable[Any]) -> str:
    """One CSV record, ending in a newline. csv quotes a field that holds its own line
    terminator ("\n" here) but not a lone "\r", which every reader takes for the end of
    a record: a record holding one is written with every field quoted."""
    values = list(values)
    quoting = csv.QUOTE_ALL if any("\r" in str(value) for value in values) \
        else csv.QUOTE_MINIMAL
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n", quoting=quoting).writerow(values)
    return buffer.getvalue()


def _os_problem(error: OSError) -> str:
    return error.strerror or type(error).__name__


def complete_prefix(data: bytes) -> int:
    """The length of the longest prefix of ``data`` that ends a CSV record: a newline
    outside quotes. A writer killed mid-row leaves a partial record after it, perhaps cut
    inside a quoted field that holds newlines of its own (a multi-line error)."""
    end = len(data)
    while end > 0:
        cut = data.rfind(b"\n", 0, end)
        if cut < 0:
            return 0
        if data.count(b'"', 0, cut) % 2 == 0:  # the newline is outside quotes
            return cut + 1
        end = cut
    return 0


class ResultsFile:
    """Append-only CSV of episode rows with the ``COLUMNS`` header.

    Opening reads only: a finished file on read-only storage can be resumed (there is
    nothing to play) and summarised. The first ``append`` takes the file's lock, drops a
    partial last record a killed writer left, writes the header of a new file and upgrades
    a file of an older version (through a temporary file and ``os.replace``, so a full disk
    loses nothing). A row that cannot be written whole is cut off again, and the error is
    one line.

    The path must name the file itself: a symbolic link (dangling, or to any file) is
    refused, as the file and its side log are opened without following one, so a link
    planted where the results go cannot make a run write anywhere else.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.is_symlink():
            raise ResultsFileError(f"{self.path} is a symbolic link: give the results file "
                                   "itself (or a new path)")
        if self.path.is_dir():
            raise ResultsFileError(f"{self.path} is a folder, not a results file")
        if self.path.exists() and not self.path.is_file():
            raise ResultsFileError(f"{self.path} is not a regular file")
        self._prepared = False
        self._rows = read_rows(self.path) if self.path.exists() else []

    def rows(self) -> list[dict[str, str]]:
        """The file's rows as they were when opened, with those appended since."""
        return list(self._rows)

    def finished_keys(self) -> set[tuple[str, ...]]:
        return {resume_key(row) for row in self._rows}

    # -------------------------------------------------------------------------- writing

    def _open_locked(self):
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            handle = _open_appending(self.path)
        except OSError as error:
            raise ResultsFileError(f"cannot write {self.path}: {_os_problem(error)}") from None
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        return handle  # the lock goes with the file when it is closed

    def _prepare(self, handle) -> None:
        """Under the lock: repair the tail, write the header, or upgrade the file."""
        handle.seek(0)
        data = handle.read()
        header = self._line(COLUMNS).encode()
        if len(data) < len(header) and header.startswith(data):
            # new, or a header cut short: no row can be lost, write it whole
            handle.truncate(0)
            _write_all(handle, header, 0, self.path)
        else:
            keep = complete_prefix(data)
            if keep < len(data):
                handle.truncate(keep)
                data = data[:keep]
            if not data.startswith(header):
                self._upgrade(data)
                return
        os.fsync(handle.fileno())

    def _upgrade(self, data: bytes) -> None:
        """Rewrite a file of an older version (its columns a subset of ours) with this
        version's header, the new columns empty, into a temporary file that then replaces
        it; anything else is refused."""
        old, rows = _parse(self.path, data)
        lines = [self._line(COLUMNS)]
        lines += [self._line(row.get(column, "") for column in COLUMNS) for row in rows]
        temporary = self.path.with_name(f".{self.path.name}.upgrade-{os.getpid()}")
        try:  # a new file, never one (or a link) already there
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
            with open(os.open(temporary, flags, 0o666), "wb") as out:
                out.write("".join(lines).encode())
                out.flush()
                os.fsync(out.fileno())
            os.replace(temporary, self.path)
        except OSError as error:
            temporary.unlink(missing_ok=True)
            raise ResultsFileError(f"cannot upgrade {self.path} to this version's columns: "
                                   f"{_os_problem(error)} (the file is unchanged)") from None

    @staticmethod
    def _line(values: Iterable[str]) -> str:
        return csv_line(values)

    def prepare(self) -> None:
        """Make the file ready for appending now (repaired, upgraded, with a header), so a
        file that cannot be written fails before any episode is played."""
        if not self._prepared:
            handle = self._open_locked()
            try:
                self._prepare(handle)
            finally:
                handle.close()
            self._prepared = True

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one episode row and make it durable before returning: its free text cut
        to ``FIELD_CAP`` (the whole appended to the side log first), a value the reader
        would refuse left out and said in the row's error."""
        values = row_values(row)
        long = {column: text for column, text in values.items()
                if len(text) > FIELD_CAP and column not in RESUME_KEY}
        side = side_log_of(self.path)
        for column, text in long.items():
            values[column] = (f"{text[:FIELD_CAP]} [cut at {FIELD_CAP:,} of {len(text):,} "
                              f"characters; the whole is in {side.name}]")
        line = self._line(values[column] for column in COLUMNS).encode()
        handle = self._open_locked()
        try:
            if not self._prepared:
                self._prepare(handle)
                if os.fstat(handle.fileno()).st_ino != os.stat(self.path).st_ino:
                    handle.close()  # upgraded: the path names a new file now
                    handle = self._open_locked()
                self._prepared = True
            if long:  # under the file's lock: side-log entries in the order of the rows
                self._log_whole(side, values, long)
            size = handle.seek(0, os.SEEK_END)
            _write_all(handle, line, size, self.path)
        finally:
            handle.close()
        self._rows.append(values)

    def _log_whole(self, side: Path, values: Mapping[str, str],
                   long: Mapping[str, str]) -> None:
        """Append the whole text of each cut field to the side log, a JSON object a line
        naming the file, the episode's key and the column, fsynced before the row is
        written (a run killed between the two leaves an entry without its row, never a
        cut row without its entry)."""
        key = {column: values[column] for column in RESUME_KEY}
        lines = "".join(json.dumps({
            "file": self.path.name, "key": key, "episode": values["episode"],
            "column": column, "characters": len(text), "cut": len(text) > SIDE_LOG_CAP,
            "text": text[:SIDE_LOG_CAP]}) + "\n" for column, text in long.items())
        if side.is_symlink():
            raise ResultsFileError(f"{side} is a symbolic link: the side log of {self.path} "
                                   "must be a file of its own")
        try:
            handle = _open_appending(side)
        except OSError as error:
            raise ResultsFileError(f"cannot write {side}: {_os_problem(error)}") from None
        try:
            _write_all(handle, lines.encode(), handle.seek(0, os.SEEK_END), side)
        finally:
            handle.close()


def row_values(row: Mapping[str, Any]) -> dict[str, str]:
    """The texts of a row's columns. A number the reader would refuse (a NaN reward from
    an env, an infinite latency) is left out and the error says so, so a file never holds
    what its own reader refuses; a whole number given as a float (1.2e7 parameters) is
    written whole, and a flag as 0 or 1."""
    values, problems = {}, []
    for column in COLUMNS:
        value = row.get(column)
        if column in FLAG and value is not None and not isinstance(value, str):
            value = int(bool(value))  # numpy's bool too
        elif column in WHOLE and isinstance(value, float) and value.is_integer():
            value = int(value)
        text = format_value(value)
        problem = number_problem(column, text) if text else None
        if problem is not None:
            if column in FILLED:  # the harness always writes these: a caller's bug
                raise ResultsFileError(f"a row's {column} is {_shown(text)}, {problem}")
            problems.append(f"{column} was {_shown(text)}, {problem}, and is left out")
            text = ""
        values[column] = text
    if problems:
        values["error"] = "; ".join(filter(None, [values["error"], *problems]))
    return values


def _open_appending(path: Path):
    """``path`` opened to append, unbuffered (nothing to flush behind our back), created if
    new; a symbolic link is not followed (ELOOP, said as such)."""
    flags = os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        descriptor = os.open(path, flags, 0o666)  # less the umask, as open() makes it
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise OSError(errno.ELOOP, "it is a symbolic link") from None
        raise
    return open(descriptor, "a+b", buffering=0)


def _write_all(handle, data: bytes, size: int, path: Path) -> None:
    """Write ``data`` at the end of the file (``size`` bytes before it) and fsync; on a
    full disk, cut the file back to ``size``, so no partial row stays behind."""
    try:
        view = memoryview(data)
        while view:
            written = handle.write(view)  # unbuffered: may write part of it
            view = view[written:]
        os.fsync(handle.fileno())
    except OSError as error:
        try:
            os.ftruncate(handle.fileno(), size)
            os.fsync(handle.fileno())
        except OSError:
            pass
        raise ResultsFileError(f"cannot write {path}: {_os_problem(error)}; every row "
                               "written before is kept") from None


def _parse(path: Path, data: bytes, filled: Iterable[str] = ()
           ) -> tuple[list[str], list[dict[str, str]]]:
    """The header and the complete, well-formed rows of a results file's bytes; the
    columns ``filled`` must hold a value in every row."""
    filled = frozenset(filled)
    complete = data[:complete_prefix(data)]
    if not complete and ResultsFile._line(COLUMNS).encode().startswith(data):
        return list(COLUMNS), []  # new, or a header cut short by a killed writer: no rows
    try:
        text = complete.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ResultsFileError(f"{path} is not UTF-8 text (byte {error.start} is "
                               f"{data[error.start:error.start + 1]!r})") from None
    # csv refuses a field over its limit (131,072 characters by default); no field of this
    # text is longer than the text itself. The limit is the csv module's only setting, for
    # the whole process: raised, never lowered, so no reader of another thread loses it.
    if csv.field_size_limit() < len(text):
        csv.field_size_limit(len(text))
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise ResultsFileError(f"{path} has no complete header line") from None
    except csv.Error as error:
        raise ResultsFileError(f"{path}: its header is not CSV ({error})") from None
    if not set(header) <= set(COLUMNS) or "env_id" not in header:
        unknown = sorted(set(header) - set(COLUMNS))[:3]
        raise ResultsFileError(f"{path} is not a reactvla-bench result file (its header has "
                               f"columns this version does not know: {unknown})")
    missing = [column for column in REQUIRED if column not in header]
    if missing:
        raise ResultsFileError(f"{path} lacks the required columns {missing}")
    rows = []
    try:
        for values in reader:
            if len(values) == len(header):
                row = dict(zip(header, values, strict=True))
                _check_numbers(path, reader.line_num, row, filled)
                if "executor" not in row:
                    row["executor"], row["latency_model"] = legacy_timing(row)
                if "executor_version" not in row:
                    row["executor_version"] = legacy_version(row)
                rows.append({column: row.get(column, "") for column in COLUMNS})
    except csv.Error as error:
        raise ResultsFileError(f"{path}, line {reader.line_num}: not CSV ({error})") from None
    return header, rows


def _check_numbers(path: Path, line: int, row: Mapping[str, str],
                   filled: frozenset[str]) -> None:
    """ResultsFileError, one line naming the file, line and column, for a number out of
    its column's range, or a column of ``filled`` that is empty."""
    for column, value in row.items():  # in the file's order: the first bad one is named
        if value:
            problem = number_problem(column, value)
            if problem is not None:
                raise ResultsFileError(f"{path}, line {line}: {column} is {_shown(value)}, "
                                       f"{problem}")
        elif column in filled:
            raise ResultsFileError(f"{path}, line {line}: {column} is empty, not a number")


def read_rows(path: str | Path, filled: Iterable[str] = ()) -> list[dict[str, str]]:
    """Every complete row of a result CSV, as strings keyed by column (the columns this
    version added to an older file are empty); ResultsFileError, one line, for a file that
    cannot be read or is not one, for a number out of its column's range, or for an empty
    value in a column of ``filled``."""
    path = Path(path)
    if path.exists() and not path.is_file():  # a device such as /dev/full never ends
        raise ResultsFileError(f"{path} is not a regular file")
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ResultsFileError(f"cannot read {path}: {_os_problem(error)}") from None
    return _parse(path, data, filled)[1]


def latest_rows(rows: Iterable[Mapping[str, str]]) -> list[Mapping[str, str]]:
    """One row per resume key, the newest (last written): a replayed episode supersedes
    its older row, and the duplicates of two runs that wrote the same episodes count once."""
    latest: dict[tuple[str, ...], Mapping[str, str]] = {}
    for row in rows:
        key = resume_key(row)
        latest.pop(key, None)  # keep the order of the newest rows
        latest[key] = row
    return list(latest.values())
