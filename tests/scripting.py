"""Running ``scripts/*.py`` as a user does: as a subprocess, from the repository root."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(script: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python scripts/<script> args...`` in the repository root; never raises on a non-zero exit."""
    return subprocess.run([sys.executable, f"scripts/{script}", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, check=False, timeout=timeout)


def assert_clean_error(result: subprocess.CompletedProcess, match: str = "") -> None:
    """A refused run: non-zero exit, no traceback, the last line one ``<script>: error: ...`` message."""
    assert result.returncode != 0, result.stdout[-2000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    last = result.stderr.strip().splitlines()[-1]
    assert re.match(r"^[\w.]+\.py: error: ", last), result.stderr[-2000:]
    assert re.search(match, last), (match, last)
