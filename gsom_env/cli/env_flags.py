"""``--env.<field>`` flags generated from :class:`~gsom_env.envs.config.EnvConfig`, and ``--fd.<field>``
flags from :class:`~gsom_env.recon.fd.neural.NeuralFDConfig` (help from each field's metadata, its
default shown), so every setting reaches the CLI without JSON:

    gsom-env train --task sugiyama22 --env.action_repeat 10 --env.obs local ...
    gsom-env evaluate --task hetero --policy ctrl.py:Mine --env.obs local+macro
    gsom-env fd fit cells.csv --inputs rho --out fd.safetensors --fd.learning_rate 1e-3

A value is read as JSON when it is JSON (numbers, ``[220, 270]``, ``{"tau_s": 1.0, ...}``, ``null``,
``true``), else as text (``--env.obs local``). The flags merge over ``--config JSON`` and are
validated with the rest of the config (unknown values name the key and the valid ones).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing

__all__ = ["add_env_flags", "env_flag_overrides", "add_dataclass_flags", "dataclass_flag_overrides"]

_DEST = "env__"


def _value(text: str):
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError):
        return text


def _type_name(t) -> str:
    """A short metavar for a field type: FLOAT, STR, INT, BOOL, or JSON for lists, dicts and unions."""
    simple = {float: "FLOAT", int: "INT", str: "STR", bool: "BOOL"}
    if t in simple:
        return simple[t]
    args = [a for a in typing.get_args(t) if a is not type(None)]
    if len(args) == 1 and args[0] in simple:
        return simple[args[0]] + "|null"
    return "JSON"


def add_dataclass_flags(
    p: argparse.ArgumentParser,
    cls,
    prefix: str,
    *,
    only: tuple[str, ...] | None = None,
    skip: tuple[str, ...] = (),
    title: str | None = None,
) -> None:
    """Add ``--<prefix>.<field>`` for every field of the dataclass ``cls`` (or the ``only`` ones,
    less ``skip``), in their own group, with the field's help metadata and default."""
    g = p.add_argument_group(title or f"{cls.__name__} fields (values as JSON or text)")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or (only is not None and f.name not in only):
            continue
        factory = f.default_factory
        default = f.default if f.default is not dataclasses.MISSING else factory()  # type: ignore[misc,operator]
        choices = f.metadata.get("choices")
        extra = f"; one of {', '.join(map(str, choices))}" if choices else ""
        g.add_argument(
            f"--{prefix}.{f.name}",
            dest=f"{prefix}__{f.name}",
            type=_value,
            default=argparse.SUPPRESS,  # absent flags stay out of the namespace; `null` is a value
            metavar=_type_name(hints.get(f.name)),
            help=f"{f.metadata.get('help', '')} (default: {json.dumps(default, default=str)}{extra})",
        )


def dataclass_flag_overrides(a: argparse.Namespace, prefix: str) -> dict:
    """The ``--<prefix>.<field>`` values the user gave, as a dict."""
    start = f"{prefix}__"
    return {k[len(start) :]: v for k, v in vars(a).items() if k.startswith(start)}


def add_env_flags(p: argparse.ArgumentParser, *, only: tuple[str, ...] | None = None, title: str | None = None) -> None:
    """Add ``--env.<field>`` for every EnvConfig field (or the ``only`` ones), in their own group."""
    from ..envs.config import EnvConfig

    add_dataclass_flags(
        p,
        EnvConfig,
        "env",
        only=only,
        skip=("task",),
        title=title or "env settings (EnvConfig fields; values as JSON or text)",
    )


def env_flag_overrides(a: argparse.Namespace) -> dict:
    """The ``--env.<field>`` values the user gave, as a config dict."""
    return dataclass_flag_overrides(a, "env")
