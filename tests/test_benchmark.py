"""Smoke test of ``scripts/benchmark.py --quick`` (timings are reported by the script, never asserted)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_benchmark():
    spec = importlib.util.spec_from_file_location("benchmark", ROOT / "scripts" / "benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quick_run_writes_only_where_asked(tmp_path, capsys):
    benchmark = load_benchmark()
    default = benchmark.DEFAULT_OUT
    before = default.read_bytes() if default.exists() else None
    out = tmp_path / "performance.md"
    assert benchmark.main(["--quick", "--out", str(out)]) == 0
    text = out.read_text()
    for heading in ("## Machine", "## Targets (issue 2)", "## Results", "## What is measured"):
        assert heading in text
    assert "plain NumPy" in text and "QInfer" in text and "env-steps/s" in text
    printed = capsys.readouterr().out
    assert "kernel / QInfer" in printed
    # --quick without --out leaves docs/performance.md alone
    assert benchmark.main(["--quick", "--runs", "1"]) == 0
    assert (default.read_bytes() if default.exists() else None) == before
