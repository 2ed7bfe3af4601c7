"""scripts/reproduce_paper.py: the quick mode writes its figures and its markdown page."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_script(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True,
                          check=False, timeout=300)


def test_quick_mode_writes_figures_and_page(tmp_path: Path):
    result = run_script("--quick", "--out-dir", str(tmp_path))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    page = (tmp_path / "reproduction.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", page)
    expected = {f"figures/repro-fig{n}.png" for n in ("2a", "2c", "6a", "6b", "6c", "6d")}
    expected |= {"figures/repro-supp1a.png", "figures/repro-supp1b.png"}
    assert set(images) == expected
    for image in images:
        assert (tmp_path / image).read_bytes()[:8] == PNG_MAGIC, image
    # the claims table: one row per claim, each with a computed measurement and a verdict
    rows = [ln for ln in page.splitlines() if re.match(r"^\| \[(2a|2c|6a|6b|6c|6d|supp1a|supp1b)\]", ln)]
    assert len(rows) >= 8
    assert all(re.search(r"\d\.\d\d ± \d\.\d\d", row) and re.search(r"agrees|differs|not confirmed", row)
               for row in rows)
    assert "Scale `quick`" in page


def load_script():
    """The script as a module (argument errors are checked in-process, without a subprocess start-up)."""
    spec = importlib.util.spec_from_file_location("reproduce_paper", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


def test_refuses_to_replace_page_and_rejects_unknown_figures(tmp_path: Path, capsys):
    script = load_script()
    (tmp_path / "reproduction.md").write_text("keep me\n")
    with pytest.raises(SystemExit):
        script.main(["--quick", "--out-dir", str(tmp_path), "--figures", "2a"])
    assert "--overwrite" in capsys.readouterr().err
    assert (tmp_path / "reproduction.md").read_text() == "keep me\n"
    with pytest.raises(SystemExit):
        script.main(["--quick", "--out-dir", str(tmp_path / "new"), "--figures", "7z"])
    assert "unknown figure" in capsys.readouterr().err
