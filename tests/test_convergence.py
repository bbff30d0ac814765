"""The stopping rules on hand-worked learning curves (reactvla_bench/convergence.py)."""

from __future__ import annotations

import pytest

from reactvla_bench.convergence import RULES, Point, StoppingRule, judge, label, last_gain

REACTVLA, DP, ACT = RULES["reactvla"], RULES["diffusion"], RULES["act"]


def curve(successes, losses, every=1000, **errors):
    return [Point(step=every * (i + 1), success=s, val_loss=v, **errors)
            for i, (s, v) in enumerate(zip(successes, losses, strict=True))]


# success rises to 0.55 at step 5000, then moves by less than one episode in 20; the loss
# falls by at least 2 % until step 4000 (0.5, 0.3, 0.24), then by less than 2 % of 0.24 in all
SUCCESS = [0.10, 0.30, 0.50, 0.50, 0.55, 0.55, 0.50, 0.55, 0.55, 0.50]
LOSS = [1.00, 0.50, 0.30, 0.24, 0.239, 0.238, 0.237, 0.236, 0.236, 0.236]


def test_the_last_gain_of_each_score():
    points = curve(SUCCESS, LOSS)
    assert last_gain("success", points, REACTVLA) == 5000
    assert last_gain("val_loss", points, REACTVLA) == 4000


def test_a_run_stalls_after_window_snapshots_without_a_gain():
    points = curve(SUCCESS, LOSS)
    # 5000 .. 9000: four snapshots after the last success gain: not yet
    early = judge(REACTVLA, points[:9], budget=60000)
    assert not early.converged and "still improving" in early.reason
    verdict = judge(REACTVLA, points, budget=60000)  # five after it: stalled
    assert verdict.converged and verdict.last_step == 10000
    # the best success, the later snapshot on a tie
    assert verdict.step == 9000
    assert verdict.last_gains == {"success": 5000, "val_loss": 4000}


def test_slow_progress_adds_up_to_a_gain():
    # the loss falls 1.5 % a snapshot: no single step is a 2 % gain, two together are
    losses = [1.0 * 0.985 ** i for i in range(12)]
    points = curve([0.5] * 12, losses)
    assert last_gain("val_loss", points, REACTVLA) == 11000
    assert not judge(REACTVLA, points, budget=60000).converged


def test_a_flat_success_does_not_stop_a_run_whose_loss_still_falls():
    points = curve([0.0] * 8, [1.0 * 0.9 ** i for i in range(8)])
    verdict = judge(DP, points, budget=60000)
    assert not verdict.converged and "val loss gained at step 8000" in verdict.reason


def test_diffusion_policy_needs_its_samplers_to_agree():
    stalled = curve(SUCCESS, LOSS, ddim_error=0.30, ddpm_error=0.10)
    verdict = judge(DP, stalled, budget=60000)
    assert not verdict.converged and verdict.sampler_ratio == pytest.approx(3.0)
    assert "samplers disagree" in verdict.reason
    agreeing = curve(SUCCESS, LOSS, ddim_error=0.12, ddpm_error=0.10)
    verdict = judge(DP, agreeing, budget=60000)
    assert verdict.converged and verdict.sampler_ratio == pytest.approx(1.2)
    unmeasured = judge(DP, curve(SUCCESS, LOSS), budget=60000)
    assert not unmeasured.converged and "not measured" in unmeasured.reason


def test_a_run_that_reaches_its_budget_first_is_not_converged():
    points = curve([0.1 * i for i in range(10)], LOSS)
    verdict = judge(REACTVLA, points, budget=10000)
    assert not verdict.converged
    assert verdict.reason.startswith("not converged: the budget of 10000 steps ran out")
    text = label(verdict, epochs=26.0, wall_s=7200.0, rule=REACTVLA)
    assert text.startswith("NOT converged (10000 steps, 26 epochs, 2.0 h; selected step 10000)")


def test_act_selects_by_validation_loss_and_watches_it_alone():
    losses = [1.0, 0.6, 0.5, 0.45, 0.449, 0.448, 0.45, 0.447, 0.4475]
    points = curve([None] * len(losses), losses)
    verdict = judge(ACT, points, budget=60000)
    assert verdict.step == 8000  # the lowest loss
    assert verdict.last_gains == {"val_loss": 4000}
    assert verdict.converged  # 5000 .. 9000 without a 1 % gain


def test_a_rule_must_watch_scores_it_knows():
    with pytest.raises(ValueError, match="watches"):
        StoppingRule("x", watch=("reward",), select="success")
    with pytest.raises(ValueError, match="window"):
        StoppingRule("x", watch=("success",), select="success", window=0)


def test_a_rise_below_the_gain_is_not_a_gain():
    # rates of more episodes than 20 move by less than 0.05; together they stay under it
    points = curve([0.50, 0.52, 0.53, 0.54, 0.545, 0.549], [1.0] * 6)
    assert last_gain("success", points, REACTVLA) == 1000
    assert last_gain("success", curve([0.50, 0.52, 0.55], [1.0] * 3), REACTVLA) == 3000


def test_train_until_converged_trains_scores_judges_and_resumes(tmp_path):
    """The driver end to end on a tiny Diffusion Policy: a snapshot every 2 steps on a
    budget of 4, each scored (rollouts, validation loss, both samplers' offline error), the
    verdict and label written; run again, it trains and plays nothing more."""
    pytest.importorskip("torch")
    import json
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from reactvla_bench.collect import collect

    small = {"max_episode_steps": 24, "image_size": 32}
    collect("RoboIMI-Transfer-v0", 2, tmp_path / "d.hdf5", env_kwargs=small, keep_failed=True,
            progress=False)
    collect("RoboIMI-Transfer-v0", 1, tmp_path / "v.hdf5", seed=500, env_kwargs=small,
            keep_failed=True, progress=False)
    run = tmp_path / "run"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "train_until_converged.py"
    command = [sys.executable, str(script), "--policy", "diffusion", "--config", "tiny",
               "--data", str(tmp_path / "d.hdf5"), "--val-data", str(tmp_path / "v.hdf5"),
               "--out", str(run), "--env", "RoboIMI-Transfer-v0", "--env-kwargs",
               "max_episode_steps=24", "image_size=32", "--val-seed", "500",
               "--val-episodes", "1", "--every", "2", "--budget", "4", "--offline-demos", "1"]
    first = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr[-2000:]
    rows = (run / "convergence.csv").read_text().splitlines()
    assert rows[0] == "step,success,val_loss,ddim_error,ddpm_error"
    assert [row.split(",")[0] for row in rows[1:]] == ["2", "4"]
    assert all(all(cell for cell in row.split(",")) for row in rows[1:])  # every figure
    verdict = json.loads((run / "convergence.json").read_text())
    assert not verdict["converged"] and verdict["steps"] == 4
    assert verdict["label"].startswith("NOT converged (4 steps")
    assert "budget of 4 steps ran out" in verdict["label"]
    chosen = json.loads((run / "selected.json").read_text())
    assert chosen["training"]["label"] == verdict["label"]
    assert Path(chosen["snapshot"]).name in ("step_000002", "step_000004")
    log = (run / "training" / "log.csv").read_text()
    rollouts = (run / "convergence_rollouts.csv").read_text()
    assert len(rollouts.splitlines()) == 3  # a header and one episode per snapshot
    again = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-2000:]
    assert (run / "training" / "log.csv").read_text() == log  # nothing trained
    assert (run / "convergence_rollouts.csv").read_text() == rollouts  # nothing played
    assert (run / "convergence.csv").read_text().splitlines() == rows
    # --prune keeps the one snapshot the rule selects (and the resume state): a run that
    # goes on from there needs no other
    pruned = subprocess.run(command + ["--judge-only", "--prune"], capture_output=True,
                            text=True, timeout=900)
    assert pruned.returncode == 0, pruned.stderr[-2000:]
    assert [p.name for p in (run / "snapshots").iterdir()] == [Path(chosen["snapshot"]).name]
    assert json.loads((run / "selected.json").read_text())["snapshot"] == chosen["snapshot"]
    assert (run / "training" / "training_state.json").is_file()
    # a resumed run keeps its batch and configuration: what would change them is refused
    for extra, message in ((["--batch-size", "3"], "is trained at batch 4"),
                           (["--config-kwargs", "action_margin=0.2"],
                            "is trained with action_margin=0.0")):
        changed = subprocess.run(command + extra, capture_output=True, text=True, timeout=900)
        assert changed.returncode == 1 and message in changed.stderr, changed.stderr[-500:]
        assert "Traceback" not in changed.stderr
    assert (run / "training" / "log.csv").read_text() == log
    # a clone with the figures of steps 2 but neither the snapshot of 4 nor the training
    # state: it refuses to train a second run into the first one's curve
    (run / "convergence.csv").write_text("\n".join(rows[:2]) + "\n")
    shutil.rmtree(run / "snapshots" / "step_000004", ignore_errors=True)  # pruned or not
    (run / "training" / "training_state.json").unlink()
    orphan = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert orphan.returncode == 1 and "no training state" in orphan.stderr
    assert "Traceback" not in orphan.stderr


def test_stop_at_keeps_the_budgets_schedule_and_resumes_from_there(tmp_path):
    pytest.importorskip("torch")
    import subprocess
    import sys

    from reactvla_bench.collect import collect
    from reactvla_bench.policies.common.training import read_log
    from reactvla_bench.policies.reactvla.training import train

    collect("RoboIMI-Transfer-v0", 1, tmp_path / "d.hdf5",
            env_kwargs={"max_episode_steps": 20, "image_size": 32}, keep_failed=True,
            progress=False)
    common = dict(config_name="tiny", checkpoint_every=3, progress=False, snapshots=True,
                  warmup_steps=1)
    whole = train([str(tmp_path / "d.hdf5")], str(tmp_path / "whole"), steps=6, **common)
    half = train([str(tmp_path / "d.hdf5")], str(tmp_path / "cut"), steps=6, stop_at=3,
                 **common)
    assert half.steps == 3 and whole.steps == 6
    # stopped at 3 on the schedule of 6: the learning rate there is the whole run's
    assert read_log(tmp_path / "cut")[-1]["lr"] == read_log(tmp_path / "whole")[0]["lr"]
    assert (tmp_path / "cut" / "snapshots" / "step_000003").is_dir()
    rest = train([str(tmp_path / "d.hdf5")], str(tmp_path / "cut"), steps=6, resume=True,
                 **common)
    assert rest.steps == 3
    assert [row["step"] for row in read_log(tmp_path / "cut")] == ["3", "6"]
    assert read_log(tmp_path / "cut")[-1]["lr"] == read_log(tmp_path / "whole")[-1]["lr"]
    with pytest.raises(ValueError, match="stop_at"):
        train([str(tmp_path / "d.hdf5")], str(tmp_path / "bad"), steps=6, stop_at=7, **common)
    bad = subprocess.run([sys.executable, "-m", "reactvla_bench.cli", "train", "--policy",
                          "reactvla", "--data", str(tmp_path / "d.hdf5"), "--out",
                          str(tmp_path / "x"), "--steps", "4", "--stop-at", "5"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines() == [
        "reactvla-bench: error: --stop-at must be between 1 and --steps (4), got 5"]
