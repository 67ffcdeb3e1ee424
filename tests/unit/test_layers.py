"""The layering contract (pyproject.toml, [tool.importlinter]): the library's layers import
downward only and the services never import each other. Checked on the tree, and shown to
catch a deliberate upward import in a copy of it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("lint-imports")
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run(
        [str(exe), "--config", str(root / "pyproject.toml"), "--no-cache"],
        cwd=root, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def _copy(tmp: Path) -> Path:
    dst = tmp / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")
    for part in ("shared", "services"):
        shutil.copytree(ROOT / part, dst / part, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_the_tree_keeps_its_layers() -> None:
    res = _lint(ROOT)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "2 kept, 0 broken" in res.stdout


def test_an_upward_import_breaks_the_contract(tmp_path: Path) -> None:
    tree = _copy(tmp_path)
    render = tree / "shared" / "sim" / "render.py"  # the simulator importing learning: upward
    render.write_text(render.read_text() + "\n\ndef _bad():\n    import shared.learning.replay\n")
    res = _lint(tree)
    assert res.returncode != 0
    assert "BROKEN" in res.stdout and "shared.sim.render -> shared.learning.replay" in res.stdout


def test_a_service_importing_another_breaks_the_contract(tmp_path: Path) -> None:
    tree = _copy(tmp_path)
    actor = tree / "services" / "actor" / "config.py"
    actor.write_text(actor.read_text() + "\nimport services.learner.service  # noqa\n")
    res = _lint(tree)
    assert res.returncode != 0 and "services.actor.config -> services.learner" in res.stdout
