"""``compare``: paired statistics on hand-made rows whose answers are known in closed form."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("scipy")

from reactvla_bench.compare import (  # noqa: E402
    Selector,
    aggregate_method,
    compare_env,
    iqm,
    mcnemar_exact,
    mean_poi,
    probability_of_improvement,
    report,
)
from reactvla_bench.results import COLUMNS  # noqa: E402


def row(policy, seed, reward, success=0, env="Toy-v0", checkpoint="", **extra):
    base = {column: "" for column in COLUMNS}
    base.update(env_id=env, policy=policy, seed=str(seed), episode=str(seed), steps="10",
                cumulative_reward=str(reward), success=str(success), timing_mode="sync",
                executor="sync", policy_kwargs="{}", env_kwargs="{}", checkpoint=checkpoint,
                reference="0")
    base.update(extra)
    return base


def test_mcnemar_exact_p_values():
    # b = 8, c = 2: p = 2 * (C(10,0) + C(10,1) + C(10,2)) / 2^10 = 2 * 56 / 1024
    a = [True] * 8 + [False] * 2 + [True] * 5
    b = [False] * 8 + [True] * 2 + [True] * 5
    assert mcnemar_exact(a, b) == (8, 2, pytest.approx(112 / 1024))
    assert mcnemar_exact([True] * 5, [False] * 5) == (5, 0, pytest.approx(2 / 32))
    assert mcnemar_exact([True, False], [True, False]) == (0, 0, 1.0)  # nothing discordant


def test_probability_of_improvement_counts_ties_as_half():
    # pairs of [1, 2, 3] and [2, 2]: (1,2) x2 lose, (2,2) x2 tie, (3,2) x2 win -> 3 / 6
    assert probability_of_improvement([1, 2, 3], [2, 2]) == pytest.approx(0.5)
    assert probability_of_improvement([5, 6], [1, 2]) == 1.0
    assert probability_of_improvement([1, 2], [5, 6]) == 0.0


def test_iqm_is_the_25_percent_trimmed_mean_of_every_task_pooled():
    # 1..7 and 100 pooled from two tasks: drop 1, 2 and 7, 100 -> mean(3, 4, 5, 6) = 4.5
    # (the plain mean is 16, a 10 % trim drops nothing)
    assert iqm(np.array([1.0, 100.0, 3.0, 6.0]), np.array([2.0, 7.0, 4.0, 5.0])) == 4.5


def test_units_pair_by_replicate_and_seed_and_errors_are_left_out():
    """A's two checkpoints meet B's two in path order on each seed; A is B + 5 on every
    unit, so the paired difference is exactly 5 with a degenerate interval, P(A > B) over
    the episodes is that of the shifted sample, and A's error row is counted, not used."""
    rows = []
    for rank, (ca, cb) in enumerate([("a/s0", "b/s0"), ("a/s1", "b/s1")]):
        for seed in range(6):
            base = 10.0 * rank + seed
            rows.append(row("a", seed, base + 5, checkpoint=ca))
            rows.append(row("b", seed, base, checkpoint=cb))
    rows.append(row("a", 99, "", checkpoint="a/s0", error="boom"))
    result = compare_env(rows, Selector("a"), Selector("b"), "Toy-v0")
    assert result.units == 12 and result.a_errors == 1 and result.b_errors == 0
    assert result.difference == pytest.approx(5.0)
    assert result.difference_ci == (pytest.approx(5.0), pytest.approx(5.0))
    x = np.array([10.0 * r + s + 5 for r in range(2) for s in range(6)])
    assert result.poi == pytest.approx(probability_of_improvement(x, x - 5))
    # a unit only one method played does not count
    rows.append(row("b", 50, 0.0, checkpoint="b/s0"))
    assert compare_env(rows, Selector("a"), Selector("b"), "Toy-v0").units == 12


def test_the_paired_interval_covers_a_known_shift_and_excludes_zero():
    rng = np.random.default_rng(0)
    rows = []
    for seed in range(50):
        base = rng.normal(50, 20)  # placement difficulty, shared by both methods
        rows.append(row("a", seed, base + 3 + rng.normal(0, 1)))
        rows.append(row("b", seed, base + rng.normal(0, 1)))
    result = compare_env(rows, Selector("a"), Selector("b"), "Toy-v0")
    low, high = result.difference_ci
    assert 0 < low < 3 < high < 6  # pairing removes the shared spread of 20
    assert result.poi < 0.6  # unpaired, the shift of 3 is small against that spread


def test_a_selector_narrows_to_checkpoints_and_several_settings_are_refused():
    rows = [row("a", s, 1.0, checkpoint="ck/a-state-s0") for s in range(3)]
    rows += [row("a", s, 2.0, checkpoint="ck/a-image-s0") for s in range(3)]
    rows += [row("b", s, 0.0) for s in range(3)]
    narrowed = compare_env(rows, Selector.parse("a@ck/a-state-*"), Selector("b"), "Toy-v0")
    assert narrowed.a_mean == 1.0
    rows += [row("b", s, 0.0, policy_kwargs='{"steps": 5}') for s in range(3)]
    with pytest.raises(ValueError, match="several settings"):
        compare_env(rows, Selector("a"), Selector("b"), "Toy-v0")
    # the same checkpoint sampled two ways: the overrides choose one, {} the plain rows
    rows += [row("b", s, 4.0, policy_kwargs='{"sampler": "ddpm", "steps": 100}')
             for s in range(3)]
    a = Selector.parse("a@ck/a-state-*")
    tuned = compare_env(rows, a, Selector("b", kwargs={"steps": 100, "sampler": "ddpm"}),
                        "Toy-v0")
    assert tuned.b_mean == 4.0
    assert compare_env(rows, a, Selector("b", kwargs={}), "Toy-v0").b_mean == 0.0


def test_the_aggregate_runs_are_checkpoints_within_each_task():
    rows = []
    for env, offset in (("Toy-v0", 0.0), ("Other-v0", 100.0)):
        for ck, level in (("s0", 1.0), ("s1", 3.0)):
            rows += [row("a", s, offset + level + s, env=env, checkpoint=f"{env}/{ck}")
                     for s in range(2)]
        rows += [row("b", s, offset, env=env) for s in range(4)]
    agg = aggregate_method(rows, Selector("a"), ["Toy-v0", "Other-v0"])
    # run means: Toy 1.5, 3.5; Other 101.5, 103.5 -> trimmed mean of the middle two
    assert agg.runs == "checkpoints" and agg.tasks == 2
    assert agg.iqm == pytest.approx((3.5 + 101.5) / 2)
    value, (low, high) = mean_poi(rows, Selector("a"), Selector("b"), ["Toy-v0", "Other-v0"])
    assert value == 1.0 and low == high == 1.0
    text = report(rows, Selector("a"), Selector("b"))
    assert "| a | 2 | checkpoints |" in text and "| b | 2 | episodes |" in text


def write(path, rows):
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "reactvla_bench", "compare", *args],
                          capture_output=True, text=True)


def test_the_command_prints_the_table_and_refuses_bad_input_in_one_line(tmp_path):
    rows = [row("a", s, 10.0 + s, success=1) for s in range(8)]
    rows += [row("b", s, 0.0 + s, success=int(s < 2)) for s in range(8)]
    path = tmp_path / "results.csv"
    write(path, rows)
    done = cli(str(path), "--a", "a", "--b", "b", "--resamples", "500")
    assert done.returncode == 0, done.stderr
    assert "| Toy-v0 | 8 | cumulative reward | 13.5 | 3.5 | +10.0 [+10.0, +10.0] | 8 / 2 | " \
           "6 / 0, 0.0312 | 1.00 [1.00, 1.00] |" in done.stdout
    for args, message in [
        (["--a", "c", "--b", "b"], "no rows of c in the files"),
        (["--a", "@x", "--b", "b"], "name a policy"),
        (["--a", "a", "--b", "b", "--resamples", "5"], "--resamples must be at least 100"),
        (["--a", "a", "--b", "b", "--b-kwargs", "steps=3"], "no rows of b (steps=3)"),
    ]:
        bad = cli(str(path), *args)
        assert bad.returncode == 2 and message in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    missing = cli(str(tmp_path / "none.csv"), "--a", "a", "--b", "b")
    assert missing.returncode == 2 and "does not exist" in missing.stderr


def test_pooling_seeds_makes_one_entry_per_training_run_family():
    """Checkpoints RUN-s0, RUN-s1 (snapshots included) pool into one entry with every
    episode; without pooling they are two."""
    from reactvla_bench.summary import aggregate, seed_pool

    assert seed_pool("ck/Peg/act-state-s12/snapshots/step_000500") == "ck/Peg/act-state"
    assert seed_pool("ck/Peg/act-state-s0") == "ck/Peg/act-state"
    assert seed_pool("ck/Peg/act-small") == "ck/Peg/act-small"
    rows = [row("a", s, 1.0 * s, checkpoint="ck/a-state-s0/snapshots/step_000500",
                checkpoint_digest="d0") for s in range(3)]
    rows += [row("a", s, 10.0 + s, checkpoint="ck/a-state-s1/snapshots/step_001000",
                 checkpoint_digest="d1") for s in range(3)]
    rows += [row("hold", s, 0.0) for s in range(3)]
    assert len([a for a in aggregate(rows) if a.policy == "a"]) == 2
    pooled = {a.policy: a for a in aggregate(rows, pool_seeds=True)}
    assert pooled["a"].episodes == 6 and pooled["a"].seeds_pooled == 2
    assert pooled["a"].reward_mean == pytest.approx(6.0)
    assert pooled["a"].method == "a (a-state, 2 seeds)" and pooled["hold"].method == "hold"


def test_the_report_says_how_far_each_sides_checkpoints_trained():
    rows = [row("a", s, 1.0 + s, checkpoint="ck/a", training="NOT converged (old)")
            for s in range(3)]
    rows += [row("a", 3, 4.0, checkpoint="ck/a", training="NOT converged (8000 steps)")]
    rows += [row("b", s, float(s)) for s in range(4)]  # a reference: no checkpoint, no label
    text = report(rows, Selector("a"), Selector("b"))
    assert "Training of A (a): NOT converged (8000 steps)" in text  # the newest row's
    assert "(old)" not in text and "Training of B" not in text
