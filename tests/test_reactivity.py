"""The reactivity table from hand-made sweep rows whose scores, areas and budgets are known
in closed form."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from reactvla_bench.reactivity import curves, reactivity_table
from reactvla_bench.results import COLUMNS


def row(env, policy, executor, latency, seed, value, success=None, **extra):
    base = {column: "" for column in COLUMNS}
    simulated = executor != "sync"
    base.update(env_id=env, policy=policy, seed=str(seed), episode=str(seed), steps="10",
                cumulative_reward=str(value), success=str(int(bool(success))),
                timing_mode="simulated" if simulated else "sync", executor=executor,
                latency_model=latency if simulated else "", policy_kwargs="{}",
                env_kwargs="{}", checkpoint="", normalised_return="", reference="0")
    base.update(extra)
    return base


# A method whose reward falls linearly from 10 (0 ms) to 0 (100 ms), then stays 0 (200 ms):
# seed 0 scores 8 and seed 1 scores 12 at 0 ms, etc. (means 10, 5, 0)
SCORES = {0: (8.0, 4.0, 0.0), 1: (12.0, 6.0, 0.0)}
LATENCIES = ("ms:0", "ms:100", "ms:200")


def sweep_rows():
    rows = [row("Toy-v0", "mine", "async", latency, seed, SCORES[seed][i])
            for seed in SCORES for i, latency in enumerate(LATENCIES)]
    rows += [row("Toy-v0", "mine", "sync", "", seed, 7.0 + 2 * seed) for seed in SCORES]
    # a flat executor: never below 90 %
    rows += [row("Toy-v0", "mine", "hold", latency, seed, 3.0)
             for seed in SCORES for latency in LATENCIES]
    return rows


def test_areas_and_budgets_are_the_closed_form_values():
    found, sync = curves(sweep_rows())
    by_executor = {c.executor: c for c in found}
    falling = by_executor["async"]
    assert [p.latency for p in falling.points] == [0.0, 100.0, 200.0]
    assert falling.means() == [10.0, 5.0, 0.0]
    # per seed: seed 0 (8 + 4) / 2 * 100 + (4 + 0) / 2 * 100 = 800 over 200 ms -> 4;
    # seed 1 -> 6; mean 5 with a t interval of two values (t_0.975, 1 df = 12.706)
    auc = falling.auc()
    assert auc.value == pytest.approx(5.0) and auc.n == 2
    assert auc.high - auc.value == pytest.approx(12.706 * (2 ** 0.5) / 2 ** 0.5, rel=1e-3)
    # anchored to the 0-latency point: 90 % of 10 is 9, crossed between 0 and 100 ms at
    # 100 * (10 - 9) / (10 - 5) = 20 ms
    assert falling.budget() == (pytest.approx(20.0), False)
    assert by_executor["hold"].budget() == (200.0, True)
    # anchored to the sync score 8: 90 % is 7.2, crossed at 100 * (10 - 7.2) / 5 = 56 ms;
    # a curve that starts below the line has a budget of its first latency
    assert sync[("Toy-v0", "mine")].value == pytest.approx(8.0)
    assert falling.budget(8.0) == (pytest.approx(56.0), False)
    assert by_executor["hold"].budget(8.0) == (0.0, False)


def test_the_table_has_a_column_per_point_and_the_scores():
    table = reactivity_table(sweep_rows())
    titles = [column.title for column in table.columns]
    assert titles == ["Method", "Env", "Executor", "Sync", "0 ms", "100 ms", "200 ms", "AUC",
                      "Δ vs async", "Budget (ms)"]
    cells = {row.cells[1]: row.cells for row in table.rows}
    assert [cells["async"][i].value for i in (3, 4, 5)] == [10.0, 5.0, 0.0]
    assert cells["async"][-1].value == pytest.approx(56.0)  # anchored to sync
    assert cells["hold"][-1].value == 0.0
    assert cells["async"][2].value == pytest.approx(8.0)  # the sync score, on every row
    # hold - async per seed, over the points: seed 0 (-5 - 1 + 3) / 3, seed 1 (-9 - 3 + 3) / 3
    delta = cells["hold"][-2]
    assert delta.value == pytest.approx(-2.0) and delta.n == 2
    assert cells["async"][-2] is None  # the reference itself


def test_a_baseline_in_sync_alone_is_a_row_and_partial_curves_have_no_area():
    rows = sweep_rows() + [row("Toy-v0", "hold", "sync", "", seed, 0.0, reference="1")
                           for seed in SCORES]
    rows += [row("Toy-v0", "mine", "blend", "ms:0", seed, 1.0) for seed in SCORES]
    table = reactivity_table(rows)
    cells = {(r.name, r.cells[1]): r.cells for r in table.rows}
    baseline = cells[("hold", "sync")]
    assert baseline[2].value == 0.0 and baseline[3:] == [None] * 6
    assert [r.reference for r in table.rows if r.name == "hold"] == [True]
    assert cells[("mine", "blend")][-3] is None  # one point of three: no area
    assert cells[("mine", "async")][-3].value == pytest.approx(5.0)


def test_success_suites_score_success_with_wilson_intervals():
    rows = [row("LIBERO-Spatial-v0", "replay", "hold", latency, seed, 0.0,
                success=(seed < 3 if latency == "ms:0" else seed < 1))
            for seed in range(4) for latency in ("ms:0", "ms:100")]
    table = reactivity_table(rows)
    cells = table.rows[0].cells
    assert cells[2].value == 75.0 and cells[3].value == 25.0
    assert 0 < cells[2].low < 75.0 < cells[2].high <= 100.0
    # 90 % of 75 is 67.5: crossed at 100 * 7.5 / 50 = 15 ms
    assert cells[-1].value == pytest.approx(15.0)
    assert cells[-1].low <= 15.0 <= cells[-1].high


def test_leaderboard_cli_writes_the_table_and_plot(tmp_path):
    path = tmp_path / "sweep.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        writer.writerows(sweep_rows())
    result = subprocess.run([sys.executable, "-m", "reactvla_bench", "leaderboard", str(path),
                             "--table", "reactivity", "--plot", str(tmp_path / "r.png")],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert ("| mine | Toy-v0 | async | 8.0 | **10.0** | **5.0** | 0.0 | **5.0** | -- | **56** |"
            in result.stdout)
    assert "| mine | Toy-v0 | hold | 8.0 | 3.0 | 3.0 | **3.0** | 3.0 | -2.0 | 0 |" in result.stdout
    assert (tmp_path / "r.png").stat().st_size > 10_000
    plain = tmp_path / "plain.csv"
    with open(plain, "w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        writer.writerows([r for r in sweep_rows() if r["executor"] == "sync"])
    result = subprocess.run([sys.executable, "-m", "reactvla_bench", "leaderboard", str(plain),
                             "--table", "reactivity"], capture_output=True, text=True)
    assert result.returncode == 2 and "no sweep rows" in result.stderr


def test_unevenly_spaced_points_have_no_area_and_v1_rows_are_curves_of_their_own():
    rows = [row("Toy-v0", "mine", "async", latency, seed, 1.0 + seed)
            for seed in SCORES for latency in ("ms:0", "ms:100", "ms:300")]
    found, _ = curves(rows)
    assert found[0].auc() is None and not found[0].uniform()
    old = [dict(r, executor_version="1") for r in sweep_rows() if r["executor"] == "async"]
    new = [dict(r, executor_version="2") for r in sweep_rows()]
    table = reactivity_table(old + new)
    executors = sorted(r.cells[1] for r in table.rows)
    assert executors == ["async", "async (v1)", "hold"]
    assert any("(v1)" in note for note in table.notes)


def test_the_budget_interval_resamples_seeds_and_covers_the_budget():
    rows = [row("Toy-v0", "mine", "async", f"ms:{10 * i}", seed, max(0.0, 10.0 - i - seed % 3))
            for seed in range(12) for i in range(6)]
    rows += [row("Toy-v0", "mine", "sync", "", seed, 10.0) for seed in range(12)]
    found, sync = curves(rows)
    budget, beyond = found[0].budget(sync[("Toy-v0", "mine")].value)
    low, high = found[0].budget_interval({seed: 10.0 for seed in range(12)})
    assert not beyond and low <= budget <= high and high - low > 0


def test_the_cells_table_pairs_each_executor_with_async_at_the_same_delay_and_s():
    # 4 seeds at 2 steps of delay: async succeeds on seeds 0, 1; rtc on 1, 2, 3; hold on 0.
    # rtc - async per seed: -100, 0, +100, +100 -> +25 points
    wins = {"async:s=d": {0, 1}, "rtc:s=d": {1, 2, 3}, "hold:s=d": {0}}
    rows = [row("LIBERO-Spatial-v0", "flow", executor, "steps:2", seed, 0.0,
                success=seed in won, hold_fraction="0.25", reaction_steps="3",
                disturbance_step="40", steps_to_success="50" if seed in won else "",
                infeasible_calls="1" if executor == "hold:s=d" else "0")
            for executor, won in wins.items() for seed in range(4)]
    from reactvla_bench.reactivity import reactivity_cells

    table = reactivity_cells(rows)
    titles = [c.title for c in table.columns]
    by = {r.cells[1]: dict(zip(titles[1:], r.cells, strict=True)) for r in table.rows}
    assert by["rtc:s=d"]["Success (%)"].value == 75.0
    assert by["rtc:s=d"]["Δ vs async"].value == pytest.approx(25.0)
    assert by["hold:s=d"]["Δ vs async"].value == pytest.approx(-25.0)
    assert by["async:s=d"]["Δ vs async"] is None
    # restricted mean: rtc 3 successes at 50, one failure at its 10 steps played
    assert by["rtc:s=d"]["Steps to success"].value == pytest.approx((3 * 50 + 10) / 4)
    assert by["hold:s=d"]["Hold (%)"].value == pytest.approx(25.0)
    assert by["hold:s=d"]["Infeasible (%)"] == 100.0 and by["rtc:s=d"]["Infeasible (%)"] == 0
    assert by["rtc:s=d"]["Reaction (steps)"] == "3"


def test_a_task_played_with_and_without_its_disturbance_is_two_methods():
    """The disturbed and undisturbed rows of one policy never pool: two curves, two labels,
    and each cell's success counts its own rows only (disturbed: seeds 0, 1 of 4 won;
    undisturbed: all 4)."""
    from reactvla_bench.reactivity import reactivity_cells

    jump = '{"kind": "jump", "step": 45, "dx": 0.04, "dy": 0.0}'
    rows = [row("RoboIMI-PickJump-v1", "flow", "async:s=d", "steps:2", seed, 0.0,
                success=seed < 2 if planned else True, disturbance=planned)
            for planned in (jump, "") for seed in range(4)]
    found, _ = curves(rows)
    assert sorted(c.method for c in found) == ["flow [jump disturbance]",
                                               "flow [no disturbance]"]
    table = reactivity_cells(rows)
    success = {r.method: r.cells[3].value for r in table.rows}
    assert success == {"flow [jump disturbance]": 50.0, "flow [no disturbance]": 100.0}


def test_the_reaction_cell_counts_never_only_where_the_suite_measured_it():
    """Reaction 3 and 5 steps, one measured "never" (reacted = 0) and one unknown (a
    suite that cannot tell): median 4, one never. A cell of unknowns alone is empty."""
    from reactvla_bench.reactivity import reactivity_cells

    measured = [("3", "1"), ("5", "1"), ("", "0"), ("", "")]
    rows = [row("RoboIMI-PickJump-v1", "flow", "async:s=d", "steps:2", seed, 0.0,
                reaction_steps=steps, reacted=reacted, disturbance_step="40")
            for seed, (steps, reacted) in enumerate(measured)]
    rows += [row("LIBERO-Spatial-v0", "flow", "async:s=d", "steps:2", seed, 0.0,
                 disturbance_step="15") for seed in range(3)]
    table = reactivity_cells(rows)
    titles = [c.title for c in table.columns]
    reaction = {r.cells[0]: r.cells[titles.index("Reaction (steps)") - 1] for r in table.rows}
    assert reaction == {"RoboIMI-PickJump-v1": "4 (1 never)", "LIBERO-Spatial-v0": None}


def test_the_tasks_of_one_env_are_one_method_paired_by_task_and_seed():
    """LIBERO-like rows of two tasks with the same seeds (and kwargs written two ways) make
    one curve, whose points pair by (task, initial state, seed): four episodes a point,
    not two."""
    from reactvla_bench.reactivity import reactivity_cells

    rows = [row("LIBERO-Spatial-v0", "flow", "async:s=d", latency, seed, 0.0,
                success=(task + seed) % 2 == 0, task_id=str(task), init_state_id=str(seed),
                env_kwargs=f'{{"task_id": {task}}}',
                policy_kwargs='{"chunk": 10}' if task else '{"chunk":10}')
            for task in (0, 1) for seed in (0, 1) for latency in ("steps:0", "steps:2")]
    found, _ = curves(rows)
    assert len(found) == 1 and all(len(p.values) == 4 for p in found[0].points)
    table = reactivity_cells(rows)
    assert [r.cells[3].value for r in table.rows] == [50.0, 50.0]
