"""Command lines generated from config dataclasses, so that a flag and its help cannot drift from its field.

``add_options(parser, defaults)`` adds one ``--flag-name`` per field of the
dataclass instance ``defaults`` (field ``num_envs`` is ``--num-envs``), with
the field's ``help`` metadata (``ris_jax.learners.fields``) and ``defaults``' value in
the help text. Every script that configures a learner uses it, so every
script spells a field the same way. Values are only parsed here (int, float,
text, on/off, lists); whether they are allowed is decided by the config when
it is built, which raises ``ConfigError`` naming the field, the value and what
is allowed; scripts print that one line and exit with status 2.

``given(args, config_class)`` is what the command line set: flags not given
stay out of the namespace (``argparse.SUPPRESS``), so a script can tell an
explicit option from a default (presets) and build its config as
``dataclasses.replace(defaults, **given(args, type(defaults)))``.

``prefix`` (both functions) puts the fields of one config under a name, so that
several configs of one kind share a command line: prefix ``ppo`` makes field
``clip_eps`` the flag ``--ppo-clip-eps``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import typing
from typing import Any


def flag(name: str, prefix: str = "") -> str:
    """The command-line flag of a field: ``num_envs`` -> ``--num-envs`` (prefix ``ppo``: ``--ppo-num-envs``)."""
    return "--" + (f"{prefix}-" if prefix else "") + name.replace("_", "-")


def _dest(name: str, prefix: str) -> str:
    return (prefix.replace("-", "_") + "_" if prefix else "") + name


def _pair(text: str) -> tuple[str, Any]:
    """``FIELD=VALUE`` -> ``(FIELD, value)``, the value read as a Python literal when it is one (else text)."""
    name, sep, value = text.partition("=")
    if not (sep and name):
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def _argument(field: dataclasses.Field, hint: Any, default: Any, prefix: str) -> dict[str, Any]:
    """The ``add_argument`` keywords of one field, from its type hint."""
    choices = field.metadata.get("choices")  # shown as the metavar; the config checks the value
    if hint == tuple[tuple[str, Any], ...]:
        shown = " ".join(f"{k}={v!r}" for k, v in default) or "none"
    else:
        shown = (" ".join(map(str, default)) or "none") if isinstance(default, tuple) else default
    help_text = f"{field.metadata.get('help', '')} (default: {shown})".replace("%", "%%")
    keywords: dict[str, Any] = {"dest": _dest(field.name, prefix), "help": help_text}
    if hint is bool:
        keywords["action"] = argparse.BooleanOptionalAction
    elif hint in (tuple[int, ...], tuple[float, ...], tuple[str, ...]):
        item = typing.get_args(hint)[0]
        keywords.update(type=item, nargs="+", metavar={int: "N", float: "X", str: "NAME"}[item])
    elif hint == tuple[tuple[str, Any], ...]:
        keywords.update(type=_pair, nargs="+", metavar="FIELD=VALUE")
    elif hint in (int | None, float | None, str | None):
        item = next(t for t in typing.get_args(hint) if t is not type(None))
        keywords.update(type=item, metavar={int: "N", float: "X", str: "TEXT"}[item])
    elif hint in (int, float, str):
        keywords.update(type=hint, metavar="{" + ",".join(map(str, choices)) + "}" if choices else None)
    else:
        raise TypeError(f"field {field.name!r}: no command-line form for type {hint!r}")
    return keywords


def add_options(
    parser: argparse.ArgumentParser,
    defaults: Any,
    *,
    exclude: tuple[str, ...] = (),
    title: str | None = None,
    prefix: str = "",
) -> None:
    """One flag per field of the dataclass instance ``defaults``, except ``exclude``; see the module docstring."""
    hints = typing.get_type_hints(type(defaults))
    group = parser.add_argument_group(title) if title else parser
    for field in dataclasses.fields(defaults):
        if field.name in exclude:
            continue
        keywords = _argument(field, hints[field.name], getattr(defaults, field.name), prefix)
        group.add_argument(flag(field.name, prefix), default=argparse.SUPPRESS, **keywords)


def given(args: argparse.Namespace, config_class: type, prefix: str = "") -> dict[str, Any]:
    """The fields of ``config_class`` that the command line set (under ``prefix``), lists turned into tuples."""
    values = vars(args)
    given = {
        field.name: values[dest]
        for field in dataclasses.fields(config_class)
        if (dest := _dest(field.name, prefix)) in values
    }
    return {name: tuple(value) if isinstance(value, list) else value for name, value in given.items()}
