"""Command-line flags generated from typed configuration dataclasses, so every setting is declared once.

A field declared with :func:`setting` carries its flag, its help line and its deprecated
spellings beside its default; :func:`add_arguments` turns a (nested) config class into argparse
flags and :func:`build_config` turns the parsed flags, over a base config (a ``--config`` file
or the defaults), back into the config. Only the flags a user typed override the base, so
``--config run/config.json --seed 3`` reruns a saved run with another seed.

Why argparse and not tyro (which CleanRL uses): our users type the flat flags the docs use
(``--envs 8``, ``--lr 7e-5``) rather than ``--env.num-envs``; old spellings must keep working
while they warn (tyro has aliases but no deprecation); and ``eme-nav --help`` must stay quick,
without importing torch. This module is those three things and nothing more.

The module sits below every layer (it imports only the standard library and :mod:`eme_nav.errors`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from eme_nav.errors import ConfigError

_KEY = "eme_nav.setting"


@dataclasses.dataclass(frozen=True)
class Flag:
    """How a config field appears on the command line.

    Attributes:
        flag: the option, e.g. ``--total-steps``; ``None``: the field has no flag (set by the code
            or a ``--config`` file only).
        help: one line for ``--help``.
        deprecated: old spellings still accepted, each with a warning naming the new one.
        negate: for a boolean, the flag that sets the opposite of ``flag`` (``--feed-forward``
            against ``--recurrent``; ``--normalized-bonus`` against ``--raw-bonus``), so that either
            value can be typed over a ``--config`` file.
        sets: the value ``flag`` gives a boolean (``None``: the opposite of its default);
            ``negate`` gives the other.
        choices: allowed values, or a callable giving them (read when validated or shown, so a
            registry can grow after import).
        metavar: the value's placeholder in ``--help``.
    """

    flag: str | None
    help: str
    deprecated: tuple[str, ...] = ()
    negate: str | None = None
    choices: tuple[str, ...] | Callable[[], typing.Sequence[str]] | None = None
    metavar: str | None = None
    sets: bool | None = None


def setting(
    default: Any = dataclasses.MISSING,
    *,
    flag: str | None,
    help: str,
    deprecated: tuple[str, ...] = (),
    negate: str | None = None,
    choices: tuple[str, ...] | Callable[[], typing.Sequence[str]] | None = None,
    metavar: str | None = None,
    sets: bool | None = None,
    factory: Callable[[], Any] | None = None,
) -> Any:
    """A dataclass field with its command-line flag and help (see :class:`Flag`)."""
    meta = {_KEY: Flag(flag, help, deprecated, negate, choices, metavar, sets)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def flag_of(field: dataclasses.Field) -> Flag | None:
    return field.metadata.get(_KEY)


def _hints(cls: type) -> dict[str, Any]:
    module = sys.modules[cls.__module__]
    return typing.get_type_hints(cls, vars(module))


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def optional_type(tp: Any) -> tuple[Any, bool]:
    """``(T, optional)`` for ``T | None``, else ``(tp, False)``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def walk(cls: type, prefix: str = "") -> typing.Iterator[tuple[str, dataclasses.Field, Any]]:
    """Every leaf field of a nested config class as ``(dotted path, field, type)``."""
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if _is_config(tp) and flag_of(f) is None:
            yield from walk(tp, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", f, tp


def key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as JSON where it parses (numbers, true/false), else as text."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r}: write KEY=VALUE, e.g. updates=64")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


class Setting(argparse.Action):
    """Stores a generated flag's value under its dotted path and warns on a deprecated spelling."""

    def __init__(self, option_strings, dest, kind: str, deprecated=(), const_value=None, replacement="", **kwargs):
        self.kind, self.deprecated, self.const_value, self.replacement = kind, deprecated, const_value, replacement
        if kind == "const":
            kwargs["nargs"] = 0
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string in self.deprecated:
            print(
                f"eme-nav: warning: {option_string} is deprecated, use {self.replacement} (CHANGELOG.md)",
                file=sys.stderr,
            )
        if self.kind == "const":
            values = self.const_value
        elif self.kind == "append":
            values = [*(getattr(namespace, self.dest, None) or []), values]
        setattr(namespace, self.dest, values)


def _choices_text(choices) -> str:
    values = choices() if callable(choices) else choices
    return ", ".join(values)


class LazyHelp(str):
    """A help line whose choices are read from a registry only when ``--help`` is shown."""

    choices: Callable[[], typing.Sequence[str]]

    def __new__(cls, text: str, choices):
        obj = super().__new__(cls, text)
        obj.choices = choices
        return obj

    def render(self) -> str:
        return f"{self} (one of: {_choices_text(self.choices)})"


def add_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    skip: typing.Collection[str] = (),
    rename: Mapping[str, str] | None = None,
    prefix: str = "",
    defaults: Callable[[], Any] | None = None,
) -> dict[str, str]:
    """Add a flag for every field of ``cls`` (nested groups included) that declares one, except
    the dotted paths in ``skip``; ``rename`` gives a path another flag in this command. Returns
    ``{dest: flag}`` with ``dest`` the dotted path under ``prefix`` (errors name the flag).
    ``defaults``: what makes the instance whose values ``--help`` shows, where they are not the
    fields' own (a template's); called only when the help is shown."""
    rename = rename or {}
    flags: dict[str, str] = {}
    for path, f, tp in walk(cls):
        meta = flag_of(f)
        if meta is None or meta.flag is None or path in skip:
            continue
        flag = rename.get(path, meta.flag)
        default = _field_default(f)  # not cls(): its checks may import a registry (and torch)
        dest = prefix + path
        tp, optional = optional_type(tp)
        help_text: str = LazyHelp(meta.help, meta.choices) if callable(meta.choices) else meta.help
        common: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS, "help": help_text}
        if isinstance(meta.choices, tuple):
            common["choices"] = meta.choices
        if tp is bool:
            on = (not default) if meta.sets is None else meta.sets
            action = parser.add_argument(flag, action=Setting, kind="const", const_value=on, **common)
            _add_deprecated(parser, meta.deprecated, flag, dest, kind="const", const_value=on)
            if meta.negate:
                parser.add_argument(meta.negate, action=Setting, kind="const", const_value=not on, dest=dest,
                                    default=argparse.SUPPRESS, help=f"the opposite of {flag}")  # fmt: skip
            vars(action)["shown_default"] = None  # a switch: its help says what it does
            flags[dest] = flag
            continue
        origin = typing.get_origin(tp)
        metavar = meta.metavar or flag.lstrip("-").upper().replace("-", "_")
        kwargs: dict[str, Any] = {"metavar": metavar}
        if origin is dict or tp is dict:
            kwargs.update(kind="append", type=key_value, metavar=meta.metavar or "KEY=VALUE")
            default = None
        elif origin is tuple:
            kwargs.update(kind="store", nargs="*", type=_scalar(typing.get_args(tp)[0], optional=False))
            default = " ".join(map(str, default)) or None
        else:
            kwargs.update(kind="store", type=_scalar(tp, optional))
        action = parser.add_argument(flag, action=Setting, **kwargs, **common)
        _add_deprecated(parser, meta.deprecated, flag, dest, choices=common.get("choices"), **kwargs)
        # what --help shows (the real default is SUPPRESS, so that only typed flags override a base config)
        vars(action)["shown_default"] = LazyDefault(defaults, path) if defaults is not None else default
        flags[dest] = flag
    return flags


class LazyDefault:
    """A flag's default as ``--help`` shows it, read from ``make()`` only then."""

    def __init__(self, make: Callable[[], Any], path: str) -> None:
        self.make, self.path = make, path

    def value(self) -> Any:
        value = _get(self.make(), self.path)
        if isinstance(value, dict):
            return None
        return " ".join(map(str, value)) or None if isinstance(value, tuple) else value


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _add_deprecated(parser: argparse.ArgumentParser, old: tuple[str, ...], flag: str, dest: str, **kwargs: Any) -> None:
    """Old spellings of ``flag``: they set the same value, warn, and are hidden from ``--help``."""
    for name in old:
        parser.add_argument(name, action=Setting, deprecated=old, replacement=flag, dest=dest,
                            default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kwargs)  # fmt: skip


def build_config(base: Any, args: argparse.Namespace, flags: Mapping[str, str], prefix: str = "") -> Any:
    """``base`` with the flags the user typed (of those :func:`add_arguments` made under ``prefix``)."""
    values = {dest[len(prefix) :]: value for dest, value in given(args, flags).items() if dest.startswith(prefix)}
    return replace_paths(base, values) if values else base


def _scalar(tp: Any, optional: bool = False) -> Callable[[str], Any]:
    if tp is bool:
        return lambda s: s.lower() in ("1", "true", "yes")
    if tp in (int, float):

        def parse(text: str) -> Any:
            if optional and text.lower() in ("none", "default"):
                return None
            try:
                return tp(text)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{text!r} is not {'an integer' if tp is int else 'a number'}"
                ) from None

        parse.__name__ = tp.__name__
        return parse
    return str


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def given(args: argparse.Namespace, flags: Mapping[str, str]) -> dict[str, Any]:
    """The generated flags the user typed, as ``{dotted path: value}`` (``flags`` from :func:`add_arguments`)."""
    return {path: getattr(args, path) for path in flags if hasattr(args, path)}


def replace_paths(config: Any, values: Mapping[str, Any]) -> Any:
    """``config`` with the dotted paths in ``values`` replaced (nested frozen dataclasses rebuilt once each)."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for path, value in values.items():
        head, _, rest = path.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[head] = value
    for head, inner in nested.items():
        top[head] = replace_paths(getattr(config, head), inner)
    hints = _hints(type(config))
    for name, value in list(top.items()):
        tp, _ = optional_type(hints[name])
        if typing.get_origin(tp) is tuple and isinstance(value, list):
            top[name] = tuple(value)
        elif (typing.get_origin(tp) is dict or tp is dict) and isinstance(value, list):
            top[name] = {**getattr(config, name), **dict(value)}
    return dataclasses.replace(config, **top)


def from_dict(cls: type, data: Mapping[str, Any], where: str) -> Any:
    """A nested config from plain data (a YAML/JSON file's), refusing keys it does not know."""
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown setting(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    values: dict[str, Any] = {}
    for name, value in data.items():
        tp, _ = optional_type(hints[name])
        if _is_config(tp) and isinstance(value, Mapping):
            values[name] = from_dict(tp, value, f"{where}.{name}")
        elif typing.get_origin(tp) is tuple and isinstance(value, list):
            values[name] = tuple(value)
        else:
            values[name] = value
    return cls(**values)


def to_dict(config: Any) -> dict[str, Any]:
    """Plain data for a config file (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def read_file(path: str | Path) -> dict[str, Any]:
    """A ``--config`` file: YAML (``.yaml``/``.yml``) or JSON (a run folder's ``config.json``)."""
    path = Path(path)
    if path.is_dir():
        path = path / "config.json"
    if not path.is_file():
        raise ConfigError(f"--config {path}: no such file (give a .yaml file or a run folder's config.json)")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # the parser's own message names the line
        raise ConfigError(f"--config {path} does not parse: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--config {path} must hold a mapping of settings, got {type(data).__name__}")
    return data


def settings_table(cls: type) -> str:
    """A Markdown table of a config's settings (dotted name, flag, default, help), for the docs."""
    defaults = cls()
    rows = ["| setting | flag | default | what it is |", "|---|---|---|---|"]
    for path, f, _ in walk(cls):
        meta = flag_of(f)
        value = _get(defaults, path)
        flag = "" if meta is None or meta.flag is None else f"`{meta.flag}`"
        if meta is not None and meta.negate:
            flag += f" / `{meta.negate}`"
        help_text = "" if meta is None else meta.help.replace("|", "\\|")
        rows.append(f"| `{path}` | {flag} | `{json.dumps(value)}` | {help_text} |")
    return "\n".join(rows) + "\n"
