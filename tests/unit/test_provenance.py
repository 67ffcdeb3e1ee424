"""The commit a result records: "+dirty" when code differs from it, not when docs/ does (the
tables, cells and plots that commands write there)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from shared.provenance import commit


def _git(tree: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(tree), *args], check=True, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip


def test_dirty_means_code_changed(tmp_path: Path) -> None:
    _git(tmp_path, "init", "-q")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "table.md").write_text("a\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    head = _git(tmp_path, "rev-parse", "HEAD")
    assert commit(tmp_path) == head
    (tmp_path / "docs" / "table.md").write_text("b\n")  # a rendered table
    (tmp_path / "new.py").write_text("")  # untracked: not part of any result
    assert commit(tmp_path) == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert commit(tmp_path) == head + "+dirty"
