"""Every reference row labelled by how far it trained (issue: baselines trained until they
stop improving): the label a checkpoint folder gives (``convergence.checkpoint_training``),
the results' ``training`` column, and the note every table shows beside its rows."""

from __future__ import annotations

import csv
import json

import pytest

from reactvla_bench import leaderboard
from reactvla_bench.convergence import checkpoint_training
from reactvla_bench.results import COLUMNS
from reactvla_bench.summary import aggregate


def checkpoint(folder, steps, **meta):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps({"train_steps": steps, **meta}))
    return folder


def test_a_checkpoint_without_a_rule_says_its_steps_epochs_and_budget(tmp_path):
    run = checkpoint(tmp_path / "run", 1000, schedule_steps=1000, train_samples=400,
                     batch_size=8)
    snap = checkpoint(run / "snapshots" / "step_000500", 500, schedule_steps=1000,
                      train_samples=400, batch_size=8)
    # 500 steps of batch 8 over 400 samples: 10 epochs
    assert checkpoint_training(str(snap)) == \
        "500 steps, 10 epochs: convergence not judged by a rule"
    assert checkpoint_training(str(run)) == (
        "1000 steps, 20 epochs, the last step of its 1000-step budget: convergence not judged "
        "by a rule, NOT shown to have converged")


def test_an_older_checkpoint_at_its_runs_last_step_is_not_shown_converged(tmp_path):
    # written before train_samples and schedule_steps were recorded
    run = checkpoint(tmp_path / "run", 8000)
    last = checkpoint(run / "snapshots" / "step_008000", 8000)
    early = checkpoint(run / "snapshots" / "step_004000", 4000)
    assert checkpoint_training(str(last)) == (
        "8000 steps, the last step of its run (its budget is not recorded): convergence not "
        "judged by a rule, NOT shown to have converged")
    assert checkpoint_training(str(early)) == "4000 steps: convergence not judged by a rule"


def test_a_judged_run_gives_its_label_to_its_selected_snapshot_only(tmp_path):
    run = checkpoint(tmp_path / "run", 6000, schedule_steps=20000)
    (run / "convergence.json").write_text(json.dumps({
        "label": "converged (6000 steps; selected step 4000): ...", "verdict": {"step": 4000}}))
    chosen = checkpoint(run / "snapshots" / "step_004000", 4000, schedule_steps=20000)
    other = checkpoint(run / "snapshots" / "step_002000", 2000, schedule_steps=20000)
    assert checkpoint_training(str(chosen)) == "converged (6000 steps; selected step 4000): ..."
    assert checkpoint_training(str(other)) == (
        "2000 steps, not the selected snapshot of its run: converged (6000 steps; selected "
        "step 4000): ...")


def test_no_checkpoint_or_no_training_record_gives_no_label(tmp_path):
    assert checkpoint_training(None) == "" and checkpoint_training("") == ""
    assert checkpoint_training(str(tmp_path / "absent")) == ""
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.json").write_text("{not json")
    assert checkpoint_training(str(tmp_path / "bad")) == ""
    checkpoint(tmp_path / "nosteps", "many")
    assert checkpoint_training(str(tmp_path / "nosteps")) == ""


def rows_file(path, rows):
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({column: row.get(column, "") for column in COLUMNS})


def row(policy, checkpoint, seed, training, success="1"):
    return {"env_id": "RoboIMI-Transfer-v1", "policy": policy, "checkpoint": checkpoint,
            "episode": str(seed), "seed": str(seed), "cumulative_reward": "1.0",
            "success": success, "steps": "10", "timing_mode": "sync", "training": training}


def test_every_table_notes_each_rows_training_the_newest_label_winning(tmp_path):
    path = tmp_path / "r.csv"
    rows_file(path, [row("reactvla", "ck/a", 0, "8000 steps: NOT converged (old)"),
                     row("reactvla", "ck/a", 1, "8000 steps: NOT converged (new)"),
                     row("act", "ck/b", 0, "converged (4000 steps)"),
                     row("hold", "", 0, "")])
    aggs = leaderboard.load([str(path)])
    for kind in ("runs", "auto", "roboimi-v1"):
        (table,) = leaderboard.tables_for(aggs, kind)
        notes = [n for n in table.notes if n.startswith("Training of")]
        assert len(notes) == 2, (kind, table.notes)  # hold has no checkpoint: no note
        assert any(n.endswith(": 8000 steps: NOT converged (new)") for n in notes)
        assert any(n.endswith(": converged (4000 steps)") for n in notes)
        text = leaderboard.render([table], "md")
        assert "NOT converged (new)" in text and "(old)" not in text


@pytest.mark.parametrize("second, said", [("converged (s1)", "converged (s1)"),
                                           ("", "no training record")])
def test_pooled_seeds_list_each_checkpoints_label(tmp_path, second, said):
    path = tmp_path / "r.csv"
    rows_file(path, [row("reactvla", "ck/reactvla-state-s0", 0, "NOT converged (s0)"),
                     row("reactvla", "ck/reactvla-state-s1", 0, second)])
    (agg,) = aggregate(list(csv.DictReader(path.open())), pool_seeds=True)
    assert agg.training == f"reactvla-state-s0: NOT converged (s0); reactvla-state-s1: {said}"


def test_a_table_notes_only_its_own_envs_labels_each_once(tmp_path):
    path = tmp_path / "r.csv"
    transfer = [row("diffusion", "ck/Transfer/diffusion-state-s0", s, "LABEL-T")
                for s in range(2)]
    pick = [{**row("diffusion", "ck/PickJump/diffusion-state-s0", s, "LABEL-P"),
             "env_id": "RoboIMI-PickJump-v1"} for s in range(2)]
    hold_only = [{**row("hold", "", s, ""), "env_id": "RoboIMI-PegSocket-v0"} for s in range(2)]
    rows_file(path, transfer + pick + hold_only)
    aggs = leaderboard.load([str(path)])
    (v1,) = leaderboard.tables_for(aggs, "roboimi-v1")  # Transfer's table, of every result
    notes = [n for n in v1.notes if n.startswith("Training of")]
    assert len(notes) == 1 and notes[0].endswith(": LABEL-T")  # not PickJump's label
    (runs,) = leaderboard.tables_for(aggs, "runs")  # a row per (method, env): each label once
    notes = [n for n in runs.notes if n.startswith("Training of")]
    assert sorted(n.rsplit(": ", 1)[1] for n in notes) == ["LABEL-P", "LABEL-T"]
    assert all(" on RoboIMI-" in n for n in notes)  # one method, two envs: each named
    (v0,) = leaderboard.tables_for(aggs, "roboimi")  # the hold policy's alone: no note
    assert [row.name for row in v0.rows] == ["hold"]
    assert not any(n.startswith("Training of") for n in v0.notes)


def test_the_reactivity_tables_note_each_checkpoint_once(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "r.csv"
    rows = []
    for executor, latency in (("sync", ""), ("async", "steps:1"), ("rtc", "steps:1")):
        rows += [{**row("reactvla", "ck/a", s, "NOT converged (8000 steps)"),
                  "executor": executor, "latency_model": latency,
                  "timing_mode": "sync" if executor == "sync" else "simulated"}
                 for s in range(3)]
    rows_file(path, rows)
    done = subprocess.run([sys.executable, "-m", "reactvla_bench", "leaderboard", str(path),
                           "--table", "reactivity-cells", "--format", "md"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("Training of ck/a: NOT converged (8000 steps)") == 1

