"""Result schema of executor version 2 (issue 31): the new columns, their ranges, and a
resume key that keeps rows of the two executor semantics apart."""

from __future__ import annotations

import csv

import pytest

from reactvla_bench import results
from reactvla_bench.results import ResultsFile, ResultsFileError, read_rows, resume_key

OLD_HEADER = ["env_id", "policy", "seed", "cumulative_reward", "success", "steps",
              "timing_mode", "latency_ms_fixed", "executor", "latency_model"]


def old_file(path):
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(OLD_HEADER)
        writer.writerow(["E", "p", 0, 1.0, 1, 10, "simulated", 100, "async", "ms:100"])
        writer.writerow(["E", "p", 0, 1.0, 1, 10, "sync", "", "sync", ""])


def test_rows_of_earlier_versions_read_as_executor_version_1_and_keep_their_keys(tmp_path):
    path = tmp_path / "old.csv"
    old_file(path)
    simulated, sync = read_rows(path)
    assert simulated["executor_version"] == "1"
    assert sync["executor_version"] == ""  # sync did not change
    # an upgrade on append writes the version into the file
    store = ResultsFile(path)
    store.append({"env_id": "E", "policy": "p", "seed": 0, "cumulative_reward": 2.0,
                  "success": True, "steps": 10, "timing_mode": "simulated",
                  "latency_ms_fixed": 100.0, "executor": "async", "latency_model": "ms:100",
                  "executor_version": 2})
    with open(path, newline="") as handle:
        written = list(csv.DictReader(handle))
    assert [row["executor_version"] for row in written] == ["1", "", "2"]
    keys = [resume_key(row) for row in read_rows(path)]
    assert len(set(keys)) == 3  # the v1 and v2 rows of one spec are different results
    assert len(store.finished_keys()) == 3


def test_a_v1_row_does_not_resume_a_v2_episode():
    row = {"env_id": "E", "policy": "p", "seed": "0", "timing_mode": "simulated",
           "executor": "async", "latency_model": "ms:100"}
    assert resume_key({**row, "executor_version": "1"}) != resume_key(
        {**row, "executor_version": "2"})
    assert resume_key({**row, "disturbance": '{"kind": "jump"}'}) != resume_key(row)


WHOLE_COLUMNS = ["executor_version", "chunk_horizon", "infeasible_calls", "disturbance_step",
                 "hold_steps", "reaction_steps"]
NON_NEGATIVE_COLUMNS = ["delay_mean", "delay_max", "execute_horizon", "hold_fraction",
                        "effective_rate_hz", "action_age_mean", "boundary_jump_mean",
                        "boundary_jump_max", "jerk_rms", "prefix_error_mean"]


@pytest.mark.parametrize("column", WHOLE_COLUMNS + NON_NEGATIVE_COLUMNS + ["reacted"])
def test_each_new_number_column_refuses_a_value_out_of_its_range(tmp_path, column):
    assert column in results.COLUMNS
    bad = {"reacted": "2"}.get(column, "1.5" if column in WHOLE_COLUMNS else "-0.5")
    path = tmp_path / "r.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["env_id", "policy", "seed", "cumulative_reward", "success", "steps",
                         column])
        writer.writerow(["E", "p", 0, 1.0, 1, 10, "1" if column == "reacted" else "2"])
        writer.writerow(["E", "p", 1, 1.0, 1, 10, bad])
    with pytest.raises(ResultsFileError, match=f"line 3: {column} is"):
        read_rows(path)
