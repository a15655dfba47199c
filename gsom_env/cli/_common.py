"""Helpers shared by the command modules: input checks, output guards, typed flags from dataclasses."""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from pathlib import Path

from ..errors import GsomError
from ..fileio import guard_outputs, require_file

__all__ = [
    "read_cells",
    "positive_float",
    "positive_int",
    "nonneg_float",
    "json_object",
    "guard",
    "add_dataclass_flags",
    "dataclass_from_flags",
    "coerce_fields",
    "add_trajectory_check_flags",
    "trajectory_checks",
]


def _typed(kind, check, desc):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {desc}") from None
        if not check(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not {desc}")
        return v

    parse.__name__ = desc
    return parse


positive_float = _typed(float, lambda v: v > 0 and v < float("inf"), "a finite number > 0")
nonneg_float = _typed(float, lambda v: v >= 0 and v < float("inf"), "a finite number >= 0")
positive_int = _typed(int, lambda v: v >= 1, "an integer >= 1")
nonneg_int = _typed(int, lambda v: v >= 0, "an integer >= 0")


def json_object(text: str) -> dict:
    try:
        v = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON ({err.msg} at character {err.pos})") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}}, got {type(v).__name__}")
    return v


def guard(outputs, inputs) -> None:
    guard_outputs(outputs, inputs)


def read_cells(path: Path, *, purpose: str = "fd", inputs: int = 1):
    """A cells table (CSV / parquet) checked for ``purpose`` (``fd`` or ``macro``; ``inputs`` = 2
    needs omega) by :func:`gsom_env.validate.validate_cells`, or one clear error naming the file,
    row and column."""
    import pandas as pd

    from ..validate import validate_cells

    p = require_file(path, "cells table")
    try:
        df = pd.read_parquet(p) if p.suffix in (".parquet", ".pq") else pd.read_csv(p)
    except pd.errors.EmptyDataError:
        df = pd.DataFrame()
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file
        raise GsomError(
            f"cells table {p} could not be read ({type(err).__name__}: {err}); give a CSV or parquet "
            "file made by `gsom-env reconstruct`"
        ) from None
    return validate_cells(df, f"cells table {p}", purpose=purpose, inputs=inputs)


# ------------------------------------------------------------------ typed flags (CleanRL-style)
def _field_type(f: dataclasses.Field, hints: dict):
    t = hints.get(f.name, f.type)
    origin = typing.get_origin(t)
    args = [a for a in typing.get_args(t) if a is not type(None)]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and len(args) == 1:
        return args[0], True
    return t, False


def coerce_fields(cls, values: dict, where: str) -> dict:
    """Check and convert ``values`` (e.g. parsed JSON) against the dataclass field types of ``cls``."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for k, v in values.items():
        if k not in fields:
            raise GsomError(f"{where} key {k!r} is not a {cls.__name__} field; valid: {', '.join(fields)}")
        t, optional = _field_type(fields[k], hints)
        out[k] = _coerce(v, t, optional, f"{where}[{k!r}]")
    return out


def _coerce(v, t, optional, where):
    from ..validate import integer, number

    if v is None:
        if optional:
            return None
        raise GsomError(f"{where} may not be null")
    origin = typing.get_origin(t)
    if t is bool:
        if not isinstance(v, bool):
            raise GsomError(f"{where} must be true or false, got {v!r}")
        return v
    if t is int:
        return integer(v, where)
    if t is float:
        return number(v, where)
    if t is str:
        if not isinstance(v, str):
            raise GsomError(f"{where} must be a string, got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise GsomError(f"{where} must be a list, got {v!r}")
        inner = typing.get_args(t)[0] if typing.get_args(t) else object
        return tuple(_coerce(x, inner, False, where) for x in v)
    if t is dict or origin is dict:
        if not isinstance(v, dict):
            raise GsomError(f"{where} must be a JSON object, got {v!r}")
        return v
    return v


def add_dataclass_flags(p: argparse.ArgumentParser, cls, *, skip=(), group: str | None = None) -> None:
    """One ``--field-name`` flag per scalar field of dataclass ``cls``; help from field metadata."""
    hints = typing.get_type_hints(cls)
    target = p.add_argument_group(group) if group else p
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        t, optional = _field_type(f, hints)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} has no default: it cannot be a command-line flag")
        helptext = f.metadata.get("help", "")
        flag = "--" + f.name.replace("_", "-")
        if t is bool:
            target.add_argument(
                flag,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=f"{helptext} (default: {default})",
            )
        elif t in (int, float, str):
            target.add_argument(
                flag,
                dest=f.name,
                type=t,
                default=None,
                metavar=t.__name__.upper(),
                help=f"{helptext} (default: {default})",
            )
        elif typing.get_origin(t) is tuple:
            inner = typing.get_args(t)[0]
            target.add_argument(
                flag,
                dest=f.name,
                type=inner,
                nargs="+",
                default=None,
                help=f"{helptext} (default: {' '.join(map(str, default))})",
            )


def dataclass_from_flags(cls, args: argparse.Namespace, base: dict | None = None, *, where: str = "flags"):
    """An instance of ``cls``: ``base`` values, then every flag the user gave (not None)."""
    values = dict(base or {})
    for f in dataclasses.fields(cls):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = list(v) if isinstance(v, (list, tuple)) else v
    return cls(**coerce_fields(cls, values, where))


# ------------------------------------------------------------------ trajectory plausibility flags
def add_trajectory_check_flags(p: argparse.ArgumentParser) -> None:
    """``--no-check-units``, ``--allow-overlap``, ``--allow-jumps`` (see
    :mod:`gsom_env.micro.plausibility`) for commands that read a trajectory table."""
    g = p.add_argument_group("plausibility checks of the trajectory (gsom_env.micro.plausibility)")
    g.add_argument(
        "--no-check-units",
        dest="check_units",
        action="store_false",
        help="do not check speed against d(position)/dt nor the magnitudes (km/h or feet caught)",
    )
    g.add_argument(
        "--allow-overlap",
        action="store_true",
        help="keep vehicles that overlap their leader (negative gaps; counted in the report)",
    )
    g.add_argument(
        "--allow-jumps",
        action="store_true",
        help="allow positions to jump back (they do when wrapped around a ring: give --ring-length-m)",
    )


def trajectory_checks(a: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`~gsom_env.micro.trajectory.validate_trajectory` from those flags."""
    return {"check_units": a.check_units, "allow_overlap": a.allow_overlap, "allow_jumps": a.allow_jumps}
