"""scripts/test.sh, the README's test command and CI's: its two pytest groups run every test file
once, and its status fails when either group fails or collects nothing (pytest's 5)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "test.sh"


def heavy_files() -> list[str]:
    block = re.search(r"^HEAVY=\((.*?)^\)", SCRIPT.read_text(), re.S | re.M)
    assert block, "scripts/test.sh has no HEAVY=( ... ) list"
    return block.group(1).split()


def checkout(tmp_path: Path, tests: dict[str, str]) -> Path:
    """A checkout with scripts/test.sh, ``.venv/bin/python`` (this interpreter) and ``tests``."""
    (tmp_path / "scripts").mkdir()
    shutil.copy(SCRIPT, tmp_path / "scripts" / "test.sh")
    (tmp_path / ".venv" / "bin").mkdir(parents=True)
    (tmp_path / ".venv" / "bin" / "python").symlink_to(sys.executable)
    (tmp_path / "tests").mkdir()
    for name, body in tests.items():
        (tmp_path / name).write_text(body)
    return tmp_path


def run(repo: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    return subprocess.run(
        ["bash", str(repo / "scripts" / "test.sh")],
        capture_output=True, text=True, timeout=300, env={**env, "TMPDIR": str(repo)},
    )  # fmt: skip


def test_heavy_names_only_files_that_exist():
    heavy = heavy_files()
    assert heavy and len(set(heavy)) == len(heavy)
    for f in heavy:
        assert (ROOT / f).is_file(), f


@pytest.mark.parametrize(
    ("failing", "want"),
    [(None, 0), ("heavy", 1), ("rest", 1), ("empty", 5)],
    ids=["both-pass", "a-heavy-test-fails", "a-rest-test-fails", "a-group-collects-nothing"],
)
def test_status_is_zero_only_when_both_groups_pass(tmp_path, failing, want):
    ok = "def test_ok():\n    assert True\n"
    bad = "def test_bad():\n    assert False\n"
    tests = {f: ok for f in heavy_files()}
    tests["tests/test_rest_a.py"] = ok
    if failing == "heavy":
        tests[heavy_files()[-1]] = bad
    elif failing == "rest":
        tests["tests/test_rest_b.py"] = bad
    elif failing == "empty":
        tests = {**{f: "" for f in heavy_files()}, "tests/test_rest_a.py": ok}
    proc = run(checkout(tmp_path, tests))
    out = proc.stdout + proc.stderr
    assert proc.returncode == want, out
    assert "group 1 of 2" in out and "group 2 of 2" in out, out
    if failing is None:  # every file once, in one of the two groups
        assert sum(int(n) for n in re.findall(r"(\d+) passed", out)) == len(tests), out
