"""Leaderboards from result CSVs whose best values are known."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from reactvla_bench import leaderboard
from reactvla_bench.results import ResultsFile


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


def test_libero_table_success_average_params_latency(libero_csv):
    (table,) = leaderboard.tables_for(leaderboard.load([libero_csv]), "libero")
    assert [c.title for c in table.columns] == ["Method", "Spatial", "Object", "Goal", "Long",
                                                "Average", "Params", "Latency (ms)"]
    rows = {row[0]: row for row in table.rows}
    assert rows["alpha"][1:5] == [90.0, 100.0, 80.0, 50.0]
    assert rows["alpha"][5] == pytest.approx(80.0)
    assert rows["beta"][5] == pytest.approx(65.0)
    text = leaderboard.to_markdown(table)
    assert "| alpha | **90.0** | **100.0** | 80.0 | **50.0** | **80.0** | **450,000,000** " \
           "| **15.0** |" in text
    assert "| beta | 60.0 | 70.0 | **90.0** | 40.0 | 65.0 | 2,000,000,000 | 80.0 |" in text


def test_html_and_csv(roboimi_csv):
    tables = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    html = leaderboard.render(tables, "html")
    assert "<td>slow</td><td><strong>400.00</strong></td><td>--</td><td>400.0</td>" in html
    assert html.count("<strong>") == 3
    csv_text = leaderboard.render(tables, "csv")
    assert csv_text.splitlines()[0] == "Method,Peg-in-Socket Reward,Object Transfer Reward," \
                                       "Latency (ms)"
    assert "**" not in csv_text


def test_latex_is_booktabs_with_bold_and_escapes(roboimi_csv):
    tables = leaderboard.tables_for(leaderboard.load([roboimi_csv]), "roboimi")
    latex = leaderboard.render(tables, "latex")
    for command in (r"\toprule", r"\midrule", r"\bottomrule", r"\begin{tabular}{lccc}"):
        assert command in latex
    assert r"slow & \textbf{400.00} & -- & 400.0 \\" in latex
    assert leaderboard.latex_escape("a_b & 50%") == r"a\_b \& 50\%"


def test_latex_compiles(roboimi_csv, libero_csv, tmp_path):
    if shutil.which("pdflatex") is None:
        if os.environ.get("CI"):
            pytest.fail("CI must install texlive (scripts/setup.sh) so this test runs")
        pytest.skip("needs pdflatex (texlive-latex-recommended)")
    aggs = leaderboard.load([roboimi_csv, libero_csv])
    body = leaderboard.render(leaderboard.tables_for(aggs, "auto"), "latex")
    document = tmp_path / "board.tex"
    document.write_text("\\documentclass{article}\n\\usepackage{booktabs}\n"
                        "\\begin{document}\n" + body + "\\end{document}\n")
    result = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error",
                             document.name], cwd=tmp_path, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout[-2000:]
    assert (tmp_path / "board.pdf").stat().st_size > 1000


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
