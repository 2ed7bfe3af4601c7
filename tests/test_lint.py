"""The repository passes ruff with the rules of pyproject.toml, run by the ruff version pinned in constraints.txt."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("ruff") is None,
    reason="ruff is not installed (it comes with the dev extra: pip install -c constraints.txt -e '.[dev]')",
)


def run_ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True,
                          check=False, timeout=120)


def test_ruff_version_is_the_pinned_one():
    pin = re.search(r"^ruff==(\S+)", (ROOT / "constraints.txt").read_text(), re.MULTILINE)
    assert pin, "constraints.txt does not pin ruff"
    installed = run_ruff("--version").stdout.split()[-1]
    assert installed == pin.group(1), f"ruff {installed} is installed, constraints.txt pins {pin.group(1)}"


def test_ruff_check_passes():
    result = run_ruff("check", "--no-cache", "--output-format", "concise", ".")
    assert result.returncode == 0, f"ruff check found problems:\n{result.stdout}{result.stderr}"
