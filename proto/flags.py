"""Command-line flags read from typed settings: each setting's default and help live in one place.

A settings model (pydantic) gives every field a default and a ``description``; ``add_flag`` turns one
field into an argparse flag with that default and that help, so a CLI never types either twice
(LeRobot-style: the typed model is the source, the CLI is built from it). ``values`` reads the
parsed flags back as the model's keyword arguments.
"""

from __future__ import annotations

import argparse
import types
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticUndefined


def _unwrapped(annotation: Any) -> Any:
    """The annotation without ``| None`` (``X | None`` -> ``X``)."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return annotation


def add_flag(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    flag: str,
    model: type[BaseModel],
    field: str,
    *,
    dest: str | None = None,
    negate: bool = False,
    **overrides: Any,
) -> None:
    """Add ``flag`` for ``model.field``: its type, default and help come from the field.

    ``negate`` makes a boolean field that defaults to True a ``--no-...`` switch; a tuple field
    becomes a repeatable flag; a Literal becomes ``choices``; a field without a default a required
    flag. ``help`` stands in for a field without a description (or for a description that would
    mislead this command's user); other ``overrides`` go to argparse as they are.
    """
    info = model.model_fields[field]
    annotation = _unwrapped(info.annotation)
    default = None if info.default is PydanticUndefined else info.default
    help_text = overrides.pop("help", None) or info.description or field.replace("_", " ")
    options: dict[str, Any] = {"dest": dest or field}
    if info.is_required():  # no default to fall back on
        options["required"] = True
    if annotation is bool:
        options["action"] = "store_false" if negate else "store_true"
        options["default"] = default
    else:
        origin = typing.get_origin(annotation)
        if origin is typing.Literal:
            options["choices"] = typing.get_args(annotation)
        elif origin is tuple:
            options["action"] = "append"
            options["type"] = typing.get_args(annotation)[0]
        elif annotation in (int, float, str, Path):
            options["type"] = annotation
        options["default"] = None if origin is tuple else default
        if default is not None and default != ():
            help_text += f" (default {default})"
        if "metavar" not in overrides and annotation in (int, float):
            options["metavar"] = "N"
    parser.add_argument(flag, help=help_text, **{**options, **overrides})


def values(args: argparse.Namespace, model: type[BaseModel]) -> dict[str, Any]:
    """The model's fields that were given on the command line (None: not given, keep the default)."""
    out: dict[str, Any] = {}
    for name in model.model_fields:
        value = getattr(args, name, None)
        if value is None:
            continue
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def flag_error(exc: ValidationError, flags: dict[str, str] | None = None) -> str:
    """One line for a refused setting, naming the flag (``flags``: field -> flag, else --field-name)."""
    first = exc.errors(include_url=False)[0]
    field = str(first["loc"][0]) if first["loc"] else ""
    flag = (flags or {}).get(field, "--" + field.replace("_", "-"))
    return f"{flag}: {first['msg']}" if field else str(first["msg"])
