"""Command-line options generated from the training configurations, so that each default is written once.

A configuration dataclass (:class:`~implant_training.expert.ExpertConfig`, :class:`~implant_training.bc.BCConfig`,
:class:`~implant_training.gail.GailConfig`, :class:`~implant_training.jobs.Budgets`) declares each field with
:func:`option`: its default, what it is for (the ``--help`` text) and, where it has them, its choices. The
``implant-train`` subcommands add those fields as options (:func:`add_options`), read them back into the
configuration (:func:`from_options`), and a pipeline job's card names the equivalent command line
(:func:`command_line`), as CleanRL's ``Args`` dataclasses do with tyro.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from collections.abc import Callable
from typing import Any


def option(default: Any, help: str, choices: tuple | None = None, flag: str | None = None,
           parse: Callable[[str], Any] | None = None) -> Any:
    """A configuration field: its default, its help text, its choices, its flag where the field's own name
    would read badly on a command line (``total_steps`` -> ``--steps``), and how a command line's text becomes its
    value where the annotation's type does not say (``parse``, e.g. :func:`environment`)."""
    metadata = {"help": help, "choices": choices, "flag": flag, "parse": parse}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def flag_of(field: dataclasses.Field) -> str:
    return field.metadata.get("flag") or "--" + field.name.replace("_", "-")


def options_of(cls: type, skip: tuple[str, ...] = ()) -> list[dataclasses.Field]:
    """The fields of ``cls`` that are command-line options (those declared with :func:`option`)."""
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata and f.name not in skip]


def add_options(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """One option per field of ``cls`` (but ``skip``), typed from its annotation, with its default and help."""
    hints = typing.get_type_hints(cls)
    for field in options_of(cls, skip):
        kind, optional, many = _kind(hints[field.name])
        default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
        kwargs: dict[str, Any] = {"default": default, "help": field.metadata["help"], "dest": field.name}
        if field.metadata.get("choices"):
            kwargs["choices"] = field.metadata["choices"]
        if kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = field.metadata.get("parse") or kind
            kwargs["metavar"] = flag_of(field)[2:].upper().replace("-", "_") if not field.metadata.get("choices") \
                else None
            if many:
                kwargs["nargs"] = "+"
            if optional and default is None:  # the help says what None means; no "(default: None)" after it
                kwargs["help"] += "%(default).0s"
        parser.add_argument(flag_of(field), **kwargs)


def from_options(cls: type, args: argparse.Namespace, **fixed: Any) -> Any:
    """The configuration the parsed options describe (``fixed``: fields the command sets otherwise)."""
    values = {f.name: getattr(args, f.name) for f in options_of(cls) if hasattr(args, f.name)}
    values.update(fixed)
    for name, value in values.items():  # nargs="+" gives a list where the field holds a tuple
        field = cls.__dataclass_fields__[name]
        if isinstance(field.default, tuple) and isinstance(value, list):
            values[name] = tuple(value)
    return cls(**values)


def command_line(config: Any, skip: tuple[str, ...] = (), always: tuple[str, ...] = ()) -> list[str]:
    """The options that give ``config`` as a command line would: those that differ from the defaults, and
    ``always`` those named."""
    words: list[str] = []
    for field in options_of(type(config), skip):
        value = getattr(config, field.name)
        default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
        if value == default and field.name not in always:
            continue
        if isinstance(value, bool):
            words.append(flag_of(field) if value else "--no-" + flag_of(field)[2:])
        elif isinstance(value, (list, tuple)):
            words += [flag_of(field), *map(str, value)]
        else:
            words += [flag_of(field), str(value)]
    return words


def environment(text: str) -> str:
    """An argparse type: an environment's name in any case (``hopper`` -> ``Hopper``)."""
    from implant_core.envs import canonical_env_name

    try:
        return canonical_env_name(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _kind(annotation) -> tuple[type, bool, bool]:
    """(element type, optional, several values) of a field's annotation."""
    optional = False
    args = typing.get_args(annotation)
    if type(None) in args:
        optional = True
        annotation = next(a for a in args if a is not type(None))
        args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    if origin in (tuple, list):
        return args[0], optional, True
    return annotation, optional, False
