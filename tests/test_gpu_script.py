"""The prepared device script (benchmarks/gpu_reproduction.py) end to end at its toy size on
the CPU: demos, training under each method's stopping rule with validation and snapshots,
selection, test episodes, the training labels, the table and the comparisons."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("scipy")

ROOT = Path(__file__).resolve().parents[1]


def test_the_device_script_runs_end_to_end_at_a_tiny_budget(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_reproduction.py"),
                           "--out", str(out), "--tiny", "--tasks", "Transfer"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = (out / "report.md").read_text()
    assert report.startswith("# image reproduction") and "device cpu" in report
    for policy in ("reactvla", "act", "diffusion"):
        selected = json.loads((out / "ck" / "Transfer" / f"{policy}-tiny-s0" /
                               "selected.json").read_text())
        assert selected["rule"] == ("val_loss" if policy == "act" else "rollouts")
        assert Path(selected["snapshot"]).is_dir()
        # trained under its stopping rule: the label is the report's, beside the run
        training = selected["training"]
        assert training["budget"] == 2 and training["every"] == 1
        assert f"- Transfer, {policy}, seed 0: {training['label']}" in report
        assert (out / "ck" / "Transfer" / f"{policy}-tiny-s0" / "convergence.csv").is_file()
        assert f"{policy}-tiny-s0@step_" in report  # the selected snapshot, evaluated
    assert report.count("against") == 2  # reactvla against act, against diffusion
    assert "McNemar" in report
