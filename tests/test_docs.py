"""Docs stay true: env cards up to date, links and anchors resolve, README commands match CI, doc commands exist."""

from __future__ import annotations

import functools
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
CODE_BLOCK = re.compile(r"```(?:bash|sh|console)?\n(.*?)```", re.DOTALL)


def relative_links(page: Path) -> list[str]:
    """Link targets in a Markdown page that point inside the repository (no URL, no pure anchor)."""
    targets = [m.group(1) for m in LINK.finditer(page.read_text())]
    return [t for t in targets if not re.match(r"^[a-z]+:", t) and not t.startswith("#")]


def shell_commands(text: str) -> list[str]:
    """Non-empty, non-comment lines of the shell code blocks of a Markdown text."""
    lines = []
    for block in CODE_BLOCK.findall(text):
        lines += [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return lines


def test_env_cards_up_to_date():
    result = subprocess.run([sys.executable, "scripts/make_env_docs.py", "--check"], cwd=ROOT,
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


def heading_anchors(page: Path) -> set[str]:
    """GitHub's anchors of a Markdown page's headings: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)  # no headings inside code blocks
    headings = re.findall(r"^#{1,6} (.+?)\s*$", text, re.MULTILINE)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path):
    missing = [t for t in relative_links(page) if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_link_anchors_name_headings(page: Path):
    """``page.md#anchor`` and ``#anchor`` links point at a heading of the Markdown page they name."""
    targets = [m.group(1) for m in LINK.finditer(page.read_text()) if "#" in m.group(1)]
    broken = []
    for target in targets:
        path, anchor = target.split("#", 1)
        if re.match(r"^[a-z]+:", path):
            continue  # a URL
        linked = page if not path else page.parent / path
        if linked.suffix == ".md" and linked.exists() and anchor not in heading_anchors(linked):
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)} links to anchors that name no heading: {broken}"


def test_heading_anchors_follow_github(tmp_path: Path):
    page = tmp_path / "p.md"
    page.write_text("# Fig. 2a: Mach-Zehnder on [0, pi], c = 0\n```\n# not a heading\n```\n"
                    "## How results stay reproducible\n")
    assert heading_anchors(page) == {"fig-2a-mach-zehnder-on-0-pi-c--0", "how-results-stay-reproducible"}


def test_every_doc_page_is_linked_from_index_and_readme():
    pages = {p.resolve() for p in (ROOT / "docs").rglob("*.md")} - {(ROOT / "docs" / "index.md").resolve()}
    for hub in (ROOT / "docs" / "index.md", ROOT / "README.md"):
        linked = {(hub.parent / t.split("#")[0]).resolve() for t in relative_links(hub)}
        unlinked = sorted(str(p.relative_to(ROOT)) for p in pages - linked)
        assert not unlinked, f"{hub.relative_to(ROOT)} does not link {unlinked}"


def test_readme_install_and_test_commands_match_ci():
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    ci_commands = [ln for ln in ci if ln and not ln.startswith("#") and not ln.startswith(("set ", "cd "))]
    readme = shell_commands((ROOT / "README.md").read_text())
    install = next(ln for ln in readme if "pip install" in ln)
    assert [part.strip() for part in install.split("&&")] == ci_commands[:3]
    assert ci_commands[3] in readme, f"README has no line {ci_commands[3]!r}"


@functools.cache
def script_help(script: str) -> str:
    """``python <script> --help`` output (for options the source builds rather than spells out)."""
    return subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True,
                          check=False).stdout


def test_doc_commands_name_existing_scripts_and_options():
    """Every ``python scripts/X.py --opt`` in a doc names a script that exists and an option it defines."""
    problems = []
    for page in PAGES:
        for line in shell_commands(page.read_text()):
            for script, args in re.findall(r"python3? (scripts/[\w/]+\.py)([^|;&]*)", line):
                path = ROOT / script
                if not path.exists():
                    problems.append(f"{page.name}: {script} does not exist")
                    continue
                source = path.read_text()
                problems += [f"{page.name}: {script} has no option {opt}"
                             for opt in re.findall(r"(?<!\S)(--[\w-]+)", args)
                             if f'"{opt}"' not in source and not re.search(rf"{opt}\b", script_help(script))]
    assert not problems, problems


def test_readme_usage_example_runs():
    """The README's Python example works as printed (one FourArm episode of random feedback)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)
    assert blocks, "README has no Python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # runs the docs' example
    assert namespace["info"]["probes_used"] == 100 and namespace["terminated"]


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_quickstart_script_small(tmp_path: Path):
    """The README's main job, shrunk: it prints the table and writes the plot."""
    out = tmp_path / "quickstart.png"
    result = subprocess.run([sys.executable, "scripts/quickstart.py", "--truths", "2", "--repetitions", "1",
                             "--out", str(out)], cwd=ROOT, capture_output=True, text=True, check=False, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "random feedback" in result.stdout and "estimate" in result.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Warning" not in result.stderr, result.stderr[-2000:]  # the recommended -v1 path warns of nothing


@pytest.mark.slow
def test_lab_data_walkthrough_runs(tmp_path: Path, monkeypatch):
    """docs/lab-data.md, all its Python blocks as one script, as printed (minutes: slow)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "lab-data.md").read_text(), re.DOTALL)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile("\n".join(blocks), "docs/lab-data.md", "exec"), namespace)  # runs the docs' example
    assert (tmp_path / "lab_qloss.png").exists() and (tmp_path / "lab_cem.npz").exists()
    assert namespace["info"]["probes_used"] == 100
