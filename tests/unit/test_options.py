"""Config dataclasses as command lines: flags, defaults, nested configs, one-line errors."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from shared.envs.config import DEFAULT_RESOLUTION, EnvConfig
from shared.options import Command, add_arguments, field_docs, from_args, nested, opt, to_argv


@dataclass(frozen=True)
class Inner:
    size: int = opt(3)
    """How big."""
    name: str = opt("a", choices=("a", "b", "c"))
    """Which one."""


@dataclass(frozen=True)
class Outer:
    path: str = opt(positional=True)
    """Where."""
    inner: Inner = nested(Inner, name="b")
    count: int = opt(1)
    """How many (at least 1)."""
    tags: tuple[str, ...] = opt(("x",), flag="--tag")
    """Tags."""
    verbose: bool = opt(False)
    """Say more."""
    colour: bool = opt(True)
    """Use colour."""
    limit: float | None = opt(None)
    """An optional limit."""

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"count = {self.count}: expected >= 1")


def _parse(argv: list[str]) -> Outer:
    p = argparse.ArgumentParser()
    add_arguments(p, Outer)
    return from_args(Outer, p.parse_args(argv))


def test_defaults_come_from_the_dataclass_and_its_nested_defaults() -> None:
    cfg = _parse(["here"])
    assert cfg == Outer(path="here")
    assert cfg.inner == Inner(name="b")  # the outer config's default for its nested one
    assert cfg.tags == ("x",) and cfg.colour and not cfg.verbose and cfg.limit is None


def test_flags_override_defaults_nested_ones_too() -> None:
    cfg = _parse(["p", "--size", "7", "--name", "c", "--count", "2", "--tag", "u", "--tag", "v",
                  "--verbose", "--no-colour", "--limit", "0.5"])  # fmt: skip
    assert cfg.inner == Inner(7, "c")
    assert (cfg.count, cfg.tags, cfg.verbose, cfg.colour, cfg.limit) == (2, ("u", "v"), True,
                                                                         False, 0.5)  # fmt: skip
    # A nested flag given alone keeps the outer config's other nested defaults.
    assert _parse(["p", "--size", "9"]).inner == Inner(9, "b")


def test_help_is_the_field_docstring_with_its_default() -> None:
    assert field_docs(Outer)["count"] == "How many (at least 1)."
    p = argparse.ArgumentParser()
    add_arguments(p, Outer)
    text = p.format_help()
    assert "How many (at least 1). (default: 1)" in text and "--no-colour" in text
    assert "Which one. (default: b)" in text


def test_a_bad_value_is_one_line_naming_the_field(capsys) -> None:
    cmd = Command("outer", "test", Outer, lambda cfg, args: 0)
    assert cmd.main(["p", "--count", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dextairity outer: error: count = 0: expected >= 1"]
    with pytest.raises(SystemExit):  # argparse's own check of a choice
        cmd.main(["p", "--name", "z"])


def test_a_bug_keeps_its_traceback() -> None:
    def boom(cfg, args) -> int:
        raise KeyError("a bug")

    with pytest.raises(KeyError, match="a bug"):
        Command("outer", "test", Outer, boom).main(["p"])


def test_to_argv_rebuilds_the_same_config() -> None:
    cfg = _parse(["q", "--size", "5", "--tag", "t", "--no-colour", "--count", "4"])
    argv = to_argv(cfg)
    assert _parse(argv) == cfg
    env = EnvConfig(task="shirt", grip="point")
    p = argparse.ArgumentParser()
    add_arguments(p, EnvConfig)
    full = to_argv(env, full=True)
    assert "--resolution" in full and str(DEFAULT_RESOLUTION) in full
    assert from_args(EnvConfig, p.parse_args(full)) == env
