"""Scores that travel: the normalised return, the step of the first best reward, the steps
spent in each reward term, and the return relative to the scripted expert."""

from __future__ import annotations

import json

import pytest

from reactvla_bench import leaderboard
from reactvla_bench.evaluate import RunConfig, evaluate
from reactvla_bench.harness import count_terms
from reactvla_bench.results import ResultsFile, read_rows


def test_terms_count_the_steps_they_are_on():
    counts: dict[str, int] = {}
    for terms in ({"a": 1, "b": 0}, {"a": 1, "b": 1}, {"stage": 3}, {"stage": 0},
                  {"stage": 3}, {"stage": 1}):
        count_terms(counts, terms)
    assert counts == {"a": 2, "b": 1, "stage 3": 2, "stage 1": 1}


@pytest.mark.parametrize("env_id", ["RoboIMI-PegSocket-v1", "RoboIMI-Transfer-v1"])
def test_a_row_carries_scores_that_add_up(env_id, tmp_path):
    out = tmp_path / "r.csv"
    evaluate(RunConfig(policy="scripted", env_id=env_id, episodes=1, max_steps=400,
                       out=str(out)))
    (row,) = read_rows(out)
    reward, top = float(row["cumulative_reward"]), float(row["max_reward"])
    # the expert reaches the top reward: R / (T r_max), T the step limit
    r_max = 5.0 if "PegSocket" in env_id else 4.0
    assert top == r_max
    assert float(row["normalised_return"]) == pytest.approx(reward / (400 * r_max), rel=1e-5)
    assert 0 < int(row["steps_to_max_reward"]) <= int(row["steps_to_success"])
    terms = json.loads(row["term_steps"])
    if "PegSocket" in env_id:  # additive: each term that is on adds 1
        assert sum(terms.values()) == reward
        assert set(terms) == {"left_contacts_socket", "right_contacts_peg", "socket_airborne",
                              "peg_airborne", "peg_contacts_pin"}
    else:  # staged: the stage is the reward
        assert sum(int(key.split()[1]) * steps for key, steps in terms.items()) == reward
        # the expert's left hand closes on the box at once: stage 3 may last no step
        assert {"stage 1", "stage 2", "stage 4"} <= set(terms) <= {
            "stage 1", "stage 2", "stage 3", "stage 4"}
    # the leaderboards show them: the step of the first top reward, the steps per term
    aggs = leaderboard.load([out])
    (runs,) = leaderboard.tables_for(aggs, "runs")
    (entry,) = runs.rows
    assert runs.columns[-1].title == "Top at (step)"
    assert entry.cells[-1] == int(row["steps_to_max_reward"])
    (table,) = leaderboard.tables_for(aggs, "terms")
    assert {column.title: cell for column, cell in zip(table.columns[2:],
                                                       table.rows[0].cells[1:],
                                                       strict=True)} == terms


def test_returns_are_related_to_the_experts_on_the_same_seeds(tmp_path):
    results = ResultsFile(tmp_path / "r.csv")
    env = "RoboIMI-Transfer-v1"
    for policy, rewards in (("scripted", {0: 100.0, 1: 300.0, 2: 50.0}),
                            ("mine", {0: 50.0, 1: 150.0, 7: 999.0})):
        for seed, reward in rewards.items():
            results.append({"env_id": env, "policy": policy, "episode": seed, "seed": seed,
                            "cumulative_reward": reward, "success": 0, "steps": 10,
                            "error": ""})
    ratios = {a.policy: a.vs_expert for a in leaderboard.load([tmp_path / "r.csv"])}
    # seeds 0 and 1 in common: (50 + 150) / (100 + 300); seed 7 has no expert episode
    assert ratios == {"scripted": pytest.approx(1.0), "mine": pytest.approx(0.5)}
    (runs,) = leaderboard.tables_for(leaderboard.load([tmp_path / "r.csv"]), "runs")
    assert runs.columns[-1].title == "vs expert (%)"
    assert {row.name: row.cells[-1] for row in runs.rows} == {
        "scripted": pytest.approx(100.0), "mine": pytest.approx(50.0)}
