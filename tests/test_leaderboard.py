"""Leaderboards from result CSVs whose best values are known."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reactvla_bench import leaderboard
from reactvla_bench.results import ResultsFile
from reactvla_bench.stats import mean_interval, t_quantile_975, wilson_interval


def write_results(path, entries):
    """entries: (env_id, policy, rewards, successes, latency_ms, params)."""
    results = ResultsFile(path)
    for env_id, policy, rewards, successes, latency, params in entries:
        for seed, (reward, success) in enumerate(zip(rewards, successes, strict=True)):
            results.append({
                "env_id": env_id, "policy": policy, "checkpoint": "", "episode": seed,
                "seed": seed, "cumulative_reward": reward, "success": success, "steps": 100,
                "inference_calls": 13, "warmup_calls": 3, "latency_ms_mean": latency,
                "latency_ms_p50": latency, "latency_ms_p95": latency * 1.5,
                "latency_ms_p99": latency * 2, "wall_s": 1.0, "timing_mode": "sync",
                "policy_params": params, "error": "",
            })
    return path


@pytest.fixture
def roboimi_csv(tmp_path):
    return write_results(tmp_path / "roboimi.csv", [
        ("RoboIMI-PegSocket-v0", "fast", [100.0, 200.0], [0, 1], 5.0, 1000),
        ("RoboIMI-Transfer-v0", "fast", [50.0, 70.0], [0, 0], 5.0, 1000),
        ("RoboIMI-PegSocket-v0", "slow", [300.0, 500.0], [1, 1], 400.0, 5000),
        # "slow" has no Transfer result: that cell is missing.
        ("RoboIMI-Transfer-v0", "middle", [90.0, 110.0], [1, 0], 20.0, 3000),
    ])


@pytest.fixture
def libero_csv(tmp_path):
    entries = []
    for suite, (a, b) in {"Spatial": (9, 6), "Object": (10, 7), "Goal": (8, 9),
                          "10": (5, 4)}.items():
        entries.append((f"LIBERO-{suite}-v0", "alpha", [0.0] * 10, [1] * a + [0] * (10 - a),
                        15.0, 450_000_000))
        entries.append((f"LIBERO-{suite}-v0", "beta", [0.0] * 10, [1] * b + [0] * (10 - b),
                        80.0, 2_000_000_000))
    return write_results(tmp_path / "libero.csv", entries)


def test_roboimi_table_markdown_bolds_the_best_in_each_direction(roboimi_csv):
    text = leaderboard.render(leaderboard.tables_for(leaderboard.load([roboimi_csv]),
                                                     "roboimi"), "md")
    lines = {line.split(" | ")[0].strip("| "): line for line in text.splitlines()
             if line.startswith("| ") and "Method" not in line}
    assert lines["fast"] == "| fast | 150.00 | 60.00 | **5.0** |"
    assert lines["slow"] == "| slow | **400.00** | -- | 400.0 |"
    assert lines["middle"] == "| middle | -- | **100.00** | 20.0 |"
    assert "| Method | Peg-in-Socket Reward | Object Transfer Reward | Latency (ms) |" in text


def test_markdown_intervals_follow_each_estimate(libero_csv):
    """--intervals: alpha's 9 of 10 on Spatial shows Wilson's interval after it, in the
    column's digits; the plain table has none."""
    tables = leaderboard.tables_for(leaderboard.load([libero_csv]), "libero")
    low, high = wilson_interval(9, 10)
    plain = leaderboard.render(tables, "md")
    text = leaderboard.render(tables, "md", intervals=True)
    assert f"| alpha | **90.0** [{100 * low:.1f}, {100 * high:.1f}] | " in text
    assert "[" not in plain.split("\n", 1)[1].split("\n- ")[0]


def test_libero_table_success_average_params_latency(libero_csv):
    (table,) = leaderboard.tables_for(leaderboard.load([libero_csv]), "libero")
    assert [c.title for c in table.columns] == ["Method", "Spatial", "Object", "Goal", "Long",
                                                "Average", "Params", "Latency (ms)"]
    rows = {row.name: row for row in table.rows}
    assert [cell.value for cell in rows["alpha"].cells[:4]] == [90.0, 100.0, 80.0, 50.0]
    assert rows["alpha"].cells[4].value == pytest.approx(80.0)
    assert rows["beta"].cells[4].value == pytest.approx(65.0)
    text = leaderboard.to_markdown(table)
    assert "| alpha | **90.0** | **100.0** | 80.0 | **50.0** | **80.0** | **450M** " \
           "| **15.0** |" in text
    assert "| beta | 60.0 | 70.0 | **90.0** | 40.0 | 65.0 | 2.00B | 80.0 |" in text


def test_success_cells_carry_the_wilson_interval_and_n(libero_csv):
    (table,) = leaderboard.tables_for(leaderboard.load([libero_csv]), "libero")
    spatial = {row.name: row.cells[0] for row in table.rows}["alpha"]  # 9 of 10
    low, high = wilson_interval(9, 10)
    assert (spatial.n, spatial.low, spatial.high) == (10, pytest.approx(100 * low),
                                                      pytest.approx(100 * high))
    # the average's interval is the pooled episodes' (equal counts per suite): 32 of 40
    average = {row.name: row.cells[4] for row in table.rows}["alpha"]
    low, high = wilson_interval(32, 40)
    assert (average.n, average.low, average.high) == (40, pytest.approx(100 * low),
                                                      pytest.approx(100 * high))


def test_reward_cells_carry_the_t_interval(roboimi_csv):
    (table,) = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    peg = {row.name: row.cells[0] for row in table.rows}["fast"]  # rewards 100 and 200
    half = 12.706 * math.sqrt(5000.0) / math.sqrt(2)  # t(0.975, 1) s / sqrt(n)
    assert (peg.value, peg.n) == (150.0, 2)
    assert (peg.low, peg.high) == (pytest.approx(150 - half), pytest.approx(150 + half))


def test_a_mean_interval_is_clipped_to_the_bounds_it_is_given():
    """Three seeds at 0, 0 and 5 %: the t interval 1.67 +- 4.30 * 2.89 / sqrt(3) reaches below
    zero, which a rate cannot; with bounds (0, 100) only that side is clipped."""
    mean, low, high = mean_interval([0.0, 0.0, 5.0])
    half = t_quantile_975(2) * math.sqrt(25 / 3) / math.sqrt(3)
    assert (mean, low, high) == pytest.approx((5 / 3, 5 / 3 - half, 5 / 3 + half))
    assert mean_interval([0.0, 0.0, 5.0], (0.0, 100.0)) == pytest.approx((5 / 3, 0.0,
                                                                          5 / 3 + half))
    assert mean_interval([99.0, 100.0, 100.0], (0.0, 100.0))[2] == 100.0


def test_t_quantiles_meet_their_closed_forms():
    # df 1: tan(pi (p - 1/2)); df 2: (2p - 1) / sqrt(2 p (1 - p)); df -> inf: the normal's
    p = 0.975
    assert t_quantile_975(1) == pytest.approx(math.tan(math.pi * (p - 0.5)), abs=1e-3)
    assert t_quantile_975(2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)),
                                              abs=1e-3)
    assert t_quantile_975(10 ** 7) == pytest.approx(1.959964, abs=1e-6)
    # the table and the expansion meet at 30/31 (t(0.975, 31) = 2.0395)
    assert t_quantile_975(31) == pytest.approx(2.0395, abs=2e-4)
    assert t_quantile_975(30) > t_quantile_975(31) > t_quantile_975(120) > 1.96


def test_rows_are_sorted_by_the_headline_metric(libero_csv, roboimi_csv):
    (libero,) = leaderboard.tables_for(leaderboard.load([libero_csv]), "libero")
    assert [row.name for row in libero.rows] == ["alpha", "beta"]  # 80.0 > 65.0 average
    # RoboIMI: complete rows first, then by the mean of the task cells
    (roboimi,) = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    assert [row.name for row in roboimi.rows] == ["fast", "slow", "middle"]


def references_csv(path):
    return write_results(path, [
        ("RoboIMI-PegSocket-v0", "scripted", [900.0, 900.0], [1, 1], 3.0, None),
        ("RoboIMI-PegSocket-v0", "hold", [0.0, 0.0], [0, 0], 0.0, None),
        ("RoboIMI-PegSocket-v0", "learned", [300.0, 500.0], [1, 1], 40.0, 2000),
        ("RoboIMI-PegSocket-v0", "other", [100.0, 120.0], [0, 1], 12.0, 1000),
        ("RoboIMI-Transfer-v0", "learned", [5.0, 5.0], [0, 0], 40.0, 2000),
        ("RoboIMI-Transfer-v0", "other", [5.0, 5.0], [0, 0], 12.0, 1000),
    ])


def test_references_are_marked_listed_last_and_never_bold(tmp_path):
    (table,) = leaderboard.tables_for(leaderboard.load([references_csv(tmp_path / "r.csv")]),
                                      "roboimi")
    assert [(row.name, row.reference) for row in table.rows] == [
        ("learned", False), ("other", False), ("scripted", True), ("hold", True)]
    lines = leaderboard.to_markdown(table).splitlines()
    # scripted's 900 and hold's 0.0 ms beat every method, but only methods are compared;
    # Transfer ties at 5.00 between the methods: nothing bold there
    assert "| learned | **400.00** | 5.00 | 40.0 |" in lines
    assert "| other | 110.00 | 5.00 | **12.0** |" in lines
    assert "| scripted\u2020 | 900.00 | -- | 3.0 |" in lines
    assert "| hold\u2020 | 0.00 | -- | 0.0 |" in lines
    assert any(line.startswith("- `\u2020`: a reference point") for line in lines)
    latex = leaderboard.to_latex(table)
    assert r"scripted\textsuperscript{\dag} & 900.00" in latex
    assert latex.count(r"\textbf") == 2


def test_a_lone_method_is_never_bold(tmp_path):
    path = write_results(tmp_path / "lone.csv", [
        ("RoboIMI-PegSocket-v0", "learned", [300.0, 500.0], [1, 1], 40.0, 2000),
        ("RoboIMI-PegSocket-v0", "random", [3.0, 5.0], [0, 0], 0.1, None),
    ])
    text = leaderboard.render(leaderboard.tables_for(leaderboard.load([path]), "roboimi"), "md")
    assert "**" not in text


def test_the_reference_trait_of_a_row_wins_over_the_name(tmp_path):
    results = ResultsFile(tmp_path / "r.csv")
    for policy, reference in (("random", "0"), ("mybaseline", "1")):
        results.append({"env_id": "RoboIMI-PegSocket-v0", "policy": policy, "episode": 0,
                        "seed": 0, "cumulative_reward": 1.0, "success": 0, "steps": 5,
                        "reference": reference, "error": ""})
    marks = {a.policy: a.reference for a in leaderboard.load([tmp_path / "r.csv"])}
    assert marks == {"random": False, "mybaseline": True}


def test_long_labels_become_short_names_with_a_legend(tmp_path):
    results = ResultsFile(tmp_path / "dp.csv")
    for kwargs, latency in (('{"inference_steps": 100, "sampler": "ddpm"}', 900.0),
                            ('{"inference_steps": 10, "sampler": "ddim"}', 90.0)):
        for env_id in ("RoboIMI-PegSocket-v0", "RoboIMI-Transfer-v0"):
            results.append({
                "env_id": env_id, "policy": "diffusion", "checkpoint": "ck/diffusion-small",
                "episode": 0, "seed": 0, "cumulative_reward": 10.0, "success": 0,
                "steps": 100, "inference_calls": 13, "warmup_calls": 3,
                "latency_ms_mean": latency, "wall_s": 1.0, "timing_mode": "sync",
                "policy_kwargs": kwargs, "error": ""})
    (table,) = leaderboard.tables_for(leaderboard.load([tmp_path / "dp.csv"]), "roboimi")
    # named in the files' order; rows sorted by reward, then (a tie here) latency
    assert [row.name for row in table.rows] == ["diffusion-b", "diffusion-a"]
    assert table.legend() == [
        ("diffusion-b", "diffusion (diffusion-small; inference_steps=10, sampler=ddim)"),
        ("diffusion-a", "diffusion (diffusion-small; inference_steps=100, sampler=ddpm)")]
    latex = leaderboard.to_latex(table)
    tabular = latex[latex.index(r"\begin{tabular}{"):latex.index(r"\end{tabular}}")]
    assert "sampler" not in tabular and r"\textit{diffusion-a}: diffusion" in latex
    (runs,) = leaderboard.tables_for(leaderboard.load([tmp_path / "dp.csv"]), "runs")
    assert dict(runs.legend()) == dict(table.legend())  # the same names in every table of the files


def test_the_runs_table_compares_within_an_env(tmp_path):
    path = write_results(tmp_path / "runs.csv", [
        ("CartPole-v1", "a", [500.0], [1], 2.0, None),
        ("CartPole-v1", "b", [100.0], [0], 1.0, None),
        ("Pendulum-v1", "a", [-900.0], [0], 2.0, None),
        ("Pendulum-v1", "b", [-200.0], [0], 1.0, None),
    ])
    (table,) = leaderboard.tables_for(leaderboard.load([path]), "runs")
    lines = leaderboard.to_markdown(table).splitlines()
    # each env's best reward is bold, although CartPole's worst beats Pendulum's best
    assert "| a | CartPole-v1 | 1 | **500.00** | **100.0** | -- | 2.0 |" in lines
    assert "| b | Pendulum-v1 | 1 | **-200.00** | 0.0 | -- | **1.0** |" in lines


def test_html_and_csv(roboimi_csv):
    tables = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    html = leaderboard.render(tables, "html")
    slow = html[html.index('title="slow"'):]
    slow = slow[:slow.index("</tr>")]
    assert '<td class="num" data-v="400.0"><strong>400.00</strong><small class="ci">' in slow
    assert 'data-v="">--</td>' in slow and "n=2</small>" in slow
    assert html.count("<strong>") == 3
    csv_text = leaderboard.render(tables, "csv")
    header, first = csv_text.splitlines()[:2]
    assert header.startswith("Method,Settings,Reference,Peg-in-Socket Reward,"
                             "Peg-in-Socket Reward n,Peg-in-Socket Reward 95% low,")
    assert first.startswith("fast,fast,0,150.00,2,") and "**" not in csv_text


def test_latex_is_booktabs_with_bold_and_escapes(roboimi_csv):
    tables = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    latex = leaderboard.render(tables, "latex")
    for command in (r"\toprule", r"\midrule", r"\bottomrule", r"\begin{tabular}{lrrr}"):
        assert command in latex
    assert r"slow & \textbf{400.00} & -- & 400.0 \\" in latex
    # long titles stack on lines of their own, every word kept
    assert r"\begin{tabular}[b]{@{}c@{}}Object\\Transfer\\Reward\end{tabular}" in latex
    assert leaderboard.latex_escape("a_b & 50%") == r"a\_b \& 50\%"


COMMITTED = sorted((Path(__file__).parents[1] / "leaderboards").glob("*.csv"))


def compile_latex(body: str, folder: Path) -> str:
    """pdflatex's log of ``body`` in a two-column article (a 229.5 pt column)."""
    if shutil.which("pdflatex") is None:
        if os.environ.get("CI"):
            pytest.fail("CI must install texlive (scripts/setup.sh) so this test runs")
        pytest.skip("needs pdflatex (texlive-latex-recommended)")
    document = folder / "board.tex"
    document.write_text("\\documentclass[twocolumn]{article}\n"
                        "\\usepackage{booktabs,graphicx}\n\\begin{document}\n" + body
                        + "\\end{document}\n")
    result = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error",
                             document.name], cwd=folder, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout[-2000:]
    assert (folder / "board.pdf").stat().st_size > 1000
    return (folder / "board.log").read_text(errors="replace")


@pytest.mark.parametrize("sources", [[path] for path in COMMITTED] + [COMMITTED],
                         ids=[path.stem for path in COMMITTED] + ["all"])
def test_committed_leaderboards_fit_an_article_column(sources, tmp_path):
    body = leaderboard.render(leaderboard.tables_for(leaderboard.load(sources), "auto"),
                              "latex")
    log = compile_latex(body, tmp_path)
    assert "Overfull \\hbox" not in log, log[log.index("Overfull"):][:400]


def test_latex_compiles_and_short_tables_are_not_scaled(roboimi_csv, libero_csv, tmp_path):
    aggs = leaderboard.load([roboimi_csv, libero_csv])
    body = leaderboard.render(leaderboard.tables_for(aggs, "auto"), "latex")
    # report each table's natural width: the four-column RoboIMI table fits unscaled
    body = body.replace(r"\ifdim\wd0>", r"\typeout{WIDTH \the\wd0}\ifdim\wd0>")
    log = compile_latex(body, tmp_path)
    widths = [float(line.split()[1].rstrip("pt")) for line in log.splitlines()
              if line.startswith("WIDTH ")]
    assert len(widths) == 2 and widths[0] < 229.5
    assert "Overfull \\hbox" not in log


def test_plot_shows_the_points(roboimi_csv, tmp_path):
    import matplotlib.image

    path = tmp_path / "fig.png"
    leaderboard.plot(leaderboard.load([roboimi_csv]), path)
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 100 and image.shape[1] > 500  # two panels side by side
    # The scatter markers are matplotlib's default blue (#1f77b4): some pixels must have it.
    blue = np.all(np.abs(image[..., :3] - np.array([0.12, 0.47, 0.71])) < 0.06, axis=-1)
    assert blue.sum() > 50


def test_leaderboard_cli(roboimi_csv, tmp_path):
    out = tmp_path / "board.md"
    plot = tmp_path / "board.png"
    result = subprocess.run([sys.executable, "-m", "reactvla_bench.cli", "leaderboard",
                             str(roboimi_csv), "--format", "md", "--out", str(out),
                             "--plot", str(plot)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "**400.00**" in out.read_text() and plot.stat().st_size > 0
    missing = subprocess.run([sys.executable, "-m", "reactvla_bench.cli", "leaderboard",
                              str(tmp_path / "nope.csv")], capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1


def test_a_checkpoint_run_two_ways_is_two_methods(tmp_path):
    results = ResultsFile(tmp_path / "dp.csv")
    for kwargs, reward, latency in (('{"inference_steps": 100, "sampler": "ddpm"}', 10.0, 900.0),
                                    ('{"inference_steps": 10, "sampler": "ddim"}', 8.0, 90.0)):
        for seed in range(2):
            results.append({
                "env_id": "RoboIMI-Transfer-v0", "policy": "diffusion",
                "checkpoint": "ck/Transfer/diffusion-small", "episode": seed, "seed": seed,
                "cumulative_reward": reward, "success": 0, "steps": 100,
                "inference_calls": 13, "warmup_calls": 3, "latency_ms_mean": latency,
                "wall_s": 1.0, "timing_mode": "sync", "policy_kwargs": kwargs, "error": ""})
    aggs = leaderboard.load([tmp_path / "dp.csv"])
    assert [(a.method, a.episodes, a.reward_mean, a.latency_ms_mean) for a in aggs] == [
        ("diffusion (diffusion-small; inference_steps=100, sampler=ddpm)", 2, 10.0, 900.0),
        ("diffusion (diffusion-small; inference_steps=10, sampler=ddim)", 2, 8.0, 90.0)]
