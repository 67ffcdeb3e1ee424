"""Command-line flags from config dataclasses: one default, one docstring, in one place.

Usage::

    @dataclass(frozen=True)
    class EvalConfig:
        task: str = opt("xlarge-rect", choices=ASSET_KINDS)
        \"\"\"Cloth family to evaluate on.\"\"\"
        methods: tuple[str, ...] = opt(("dextairity-fixed",), flag="--method")
        \"\"\"Methods to run (repeatable).\"\"\"
        env: EnvConfig = nested(EnvConfig, task="xlarge-rect")   # its fields become flags too

    add_arguments(parser, EvalConfig)          # --task, --method (repeatable), --resolution ...
    cfg = from_args(EvalConfig, parser.parse_args())

Every field becomes ``--field-name`` (``flag`` renames it, ``positional`` makes it an
argument) with its attribute docstring as the help text and the dataclass's default; a flag
left out keeps that default (the parser stores nothing for it). Types: ``int``, ``float``,
``str``, ``bool`` (``--x`` when the default is False, ``--no-x`` when it is True), ``X | None``,
``tuple[X, ...]`` (a repeatable flag), and nested dataclasses (``nested``: with the defaults
this config gives them), whose fields are flattened (their names must not clash).
``parse`` turns the flag's raw value(s) into the field's value (with
``nargs``); ``cli=False`` keeps a field off the command line; ``aliases`` are other spellings
of a flag (one that was renamed).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import textwrap
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any

_MISSING = dataclasses.MISSING


def opt(
    default: Any = _MISSING,
    *,
    default_factory: Any = _MISSING,
    choices: Sequence[Any] | None = None,
    flag: str | None = None,
    positional: bool = False,
    metavar: str | None = None,
    nargs: str | int | None = None,
    parse: Callable[[Any], Any] | None = None,
    cli: bool = True,
    aliases: tuple[str, ...] = (),
) -> Any:
    """A dataclass field with its command-line details (see the module docstring);
    ``aliases``: other spellings of its flag that the parser also takes (a renamed flag)."""
    meta = {
        "aliases": tuple(aliases),
        "choices": tuple(choices) if choices is not None else None,
        "flag": flag,
        "positional": positional,
        "metavar": metavar,
        "nargs": nargs,
        "parse": parse,
        "cli": cli,
    }
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def nested(cls: type, **defaults: Any) -> Any:
    """A field holding a ``cls`` config, built from ``defaults`` (its own defaults otherwise):
    on the command line its fields are flags of their own, with these defaults."""
    return dataclasses.field(
        default_factory=lambda: cls(**defaults), metadata={"defaults": dict(defaults)}
    )


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (and its bases): the string literal written
    right under each field, whitespace collapsed."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            src = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(src).body[0].body  # type: ignore[attr-defined]
        for a, b in itertools.pairwise(body):
            if (
                isinstance(a, ast.AnnAssign)
                and isinstance(a.target, ast.Name)
                and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant)
                and isinstance(b.value.value, str)
            ):
                docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _flag(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def _default(f: dataclasses.Field, overrides: dict[str, Any] | None = None) -> Any:
    if overrides and f.name in overrides:
        return overrides[f.name]
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def _fmt_default(value: Any) -> str:
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value) or "none"
    return "none" if value is None else str(value)


def _is_nested(f: dataclasses.Field, tp: Any) -> bool:
    """A config field of a config type, whose fields become flags of their own (a dataclass
    value parsed from one flag, like a Rerun target, is not)."""
    return dataclasses.is_dataclass(tp) and f.metadata.get("parse") is None


def _leaves(
    cls: type, overrides: dict[str, Any] | None = None
) -> list[tuple[tuple[str, ...], dataclasses.Field, Any, str, Any]]:
    """(path of nested field names, field, its resolved type, its docstring, its default) of
    every field that takes a flag, nested dataclasses flattened."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init or not f.metadata.get("cli", True):
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        if _is_nested(f, tp):
            sub = _leaves(tp, f.metadata.get("defaults", {}))
            out += [((f.name, *p), ff, t, d, v) for p, ff, t, d, v in sub]
        else:
            out.append(((f.name,), f, hints[f.name], docs.get(f.name, ""), _default(f, overrides)))
    return out


def add_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """One argument per field of ``cls`` (see the module docstring)."""
    seen: dict[str, tuple[str, ...]] = {}
    for path, f, tp, doc, default in _leaves(cls):
        flag = _flag(f)
        if flag in seen:
            raise TypeError(f"{cls.__name__}: {'.'.join(path)} and {'.'.join(seen[flag])} "
                            f"would both be {flag}")  # fmt: skip
        seen[flag] = path
        meta = f.metadata
        base, _optional = _unwrap_optional(tp)
        kw: dict[str, Any] = {"dest": "__".join(path), "default": argparse.SUPPRESS}
        help_ = doc
        if meta.get("parse") is not None:
            kw["type"] = str
            if meta.get("nargs") is not None:
                kw["nargs"] = meta["nargs"]
        elif base is bool:
            kw["action"] = "store_false" if default is True else "store_true"
            if default is True and not meta.get("flag"):
                flag = "--no-" + f.name.replace("_", "-")
                help_ = f"Turn off (on by default): {help_}"
        elif typing.get_origin(base) is tuple:
            kw["action"] = "append"
            kw["type"] = typing.get_args(base)[0]
            help_ += " (repeatable)"
        else:
            kw["type"] = base
        if meta.get("choices") is not None:
            kw["choices"] = list(meta["choices"])
        if meta.get("metavar"):
            kw["metavar"] = meta["metavar"]
        elif base is not bool and meta.get("choices") is None and not meta.get("positional"):
            kw["metavar"] = f.name.upper()
        if base is not bool and default is not _MISSING:
            help_ += f" (default: {_fmt_default(default)})"
        elif default is _MISSING and not meta.get("positional"):
            kw["required"] = True
        kw["help"] = help_.replace("%", "%%")
        if meta.get("positional"):
            dest = kw.pop("dest")
            kw.pop("default")
            if default is not _MISSING:
                kw["nargs"] = "?"
                kw["default"] = argparse.SUPPRESS
            parser.add_argument(dest, **kw)
        else:
            parser.add_argument(flag, *meta.get("aliases", ()), **kw)


def from_args(cls: type, ns: argparse.Namespace | dict[str, Any], **override: Any) -> Any:
    """An instance of ``cls`` from parsed arguments (fields not given keep their defaults;
    ``override`` sets top-level fields). Its ``__post_init__`` checks run: a bad value raises
    ValueError naming the field."""
    given = vars(ns) if isinstance(ns, argparse.Namespace) else dict(ns)
    return _build(cls, given, (), {}, override)


def _build(
    cls: type, given: dict[str, Any], prefix: tuple[str, ...], base: dict, force: dict
) -> Any:
    """``cls(**base)`` with what was given on top, and ``force`` on top of that; nested
    configs built the same way from their own defaults (``nested``)."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = dict(base)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.name in force:
            kwargs[f.name] = force[f.name]
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        path = (*prefix, f.name)
        if _is_nested(f, tp) and f.metadata.get("cli", True):
            key = "__".join(path) + "__"
            if any(k.startswith(key) for k in given):
                kwargs[f.name] = _build(tp, given, path, f.metadata.get("defaults", {}), {})
            continue
        key = "__".join(path)
        if key not in given:
            continue
        value = given[key]
        parse = f.metadata.get("parse")
        if parse is not None:
            value = parse(value)
        elif typing.get_origin(tp) is tuple:
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def config_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-able data (what a run saves beside its results)."""
    return _plain(dataclasses.asdict(cfg))


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if v is None or isinstance(v, bool | int | float | str):
        return v
    return str(v)


@dataclasses.dataclass(frozen=True)
class Command:
    """A command line entry point: its config dataclass (every flag), the function that runs
    it, and flags about presentation only (``extra``: --quiet, --json) that no config holds.

    ``run(config, args)`` returns the exit code; ``args`` is the parsed namespace (with
    ``args.argv``, the raw arguments). ``main(argv)`` parses, builds the config (a bad value:
    one line naming the field, exit 2), runs it (a ``ConfigError``: one line, exit 2; any
    other exception keeps its traceback; Ctrl-C: exit 130)."""

    name: str
    help: str
    config: type
    run: Callable[[Any, argparse.Namespace], int]
    description: str = ""
    extra: Callable[[argparse.ArgumentParser], None] | None = None

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        add_arguments(parser, self.config)
        if self.extra is not None:
            self.extra(parser)
        parser.set_defaults(_command=self)

    def parser(self, prog: str | None = None) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(
            prog=prog or f"dextairity {self.name}", description=self.description or self.help
        )
        self.add_to(p)
        return p

    def main(self, argv: Sequence[str] | None = None, prog: str | None = None) -> int:
        import sys

        argv = list(sys.argv[1:] if argv is None else argv)
        args = self.parser(prog).parse_args(argv)
        args.argv = argv
        return execute(args)


def execute(args: argparse.Namespace) -> int:
    """Build the parsed command's config and run it (see ``Command``)."""
    import sys

    from shared.validation import ConfigError

    cmd: Command = args._command
    keys = {k: v for k, v in vars(args).items() if not k.startswith("_") and k != "argv"}
    try:
        cfg = from_args(cmd.config, keys)
    except ValueError as e:
        print(f"dextairity {cmd.name}: error: {e}", file=sys.stderr)
        return 2
    try:
        return int(cmd.run(cfg, args))
    except ConfigError as e:
        print(f"dextairity {cmd.name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dextairity {cmd.name}: interrupted", file=sys.stderr)
        return 130


def quiet_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def to_argv(cfg: Any, only: Sequence[str] | None = None, full: bool = False) -> list[str]:
    """The flags that make ``cfg`` again from its class's defaults (a process handing its
    settings on to a child: ``launch`` to its learner and actors). ``only``: these top-level
    fields (nested configs included whole); ``full``: defaults too (for a child whose own
    defaults may differ)."""
    out: list[str] = []
    cls = type(cfg)
    for path, f, tp, _doc, default in _leaves(cls):
        if only is not None and path[0] not in only:
            continue
        value = cfg
        for name in path:
            value = getattr(value, name)
        if value == default and not full:
            continue
        base, _ = _unwrap_optional(tp)
        flag = _flag(f)
        if f.metadata.get("positional"):
            out.append(str(value))
        elif f.metadata.get("parse") is not None:
            out += list(value.argv()) if hasattr(value, "argv") else [flag, str(value)]
        elif base is bool:
            if bool(value) != bool(default):  # only the flag that changes it exists
                out.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif typing.get_origin(base) is tuple:
            for v in value:
                out += [flag, str(v)]
        elif value is not None:
            out += [flag, str(value)]
    return out
