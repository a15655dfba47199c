"""A user's Python controller (``module:callable`` or ``path/to/file.py:callable``) as a batched
policy: the code the evaluation runs for it, in the isolated child process of
:mod:`agents.isolation` (and in-process only when the caller asks, ``isolate=False``).

A function is called with one observation (obs_dim,) and returns the action (slots,); a
function that handles a batch (E, obs_dim) -> (E, slots) is called once per step with the whole
batch (tried on the first call). A class is instantiated (with the env config if its
constructor takes an argument; the config holds the interface and the task's physics, never the
episode's ring length or seed) and its ``act(obs)`` (or ``__call__``) is used the same way, its
``reset()`` (or ``reset(mask)``) at episode starts.

This module imports only numpy and :mod:`gsom_env.errors`, so the child starts quickly.
With ``guard=True`` every call into the user's code re-raises its exception (even
``SystemExit``) as :class:`UserCodeError`, so the child can tell "the controller raised" from
"the controller returned an invalid action" (:class:`InvalidAction`).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gsom_env.errors import GsomError

__all__ = [
    "PythonPolicy",
    "InvalidAction",
    "UserCodeError",
    "import_callable",
    "make_python_policy",
    "public_config",
    "PRIVATE_CONFIG_KEYS",
]

# env config keys a controller is never given: the episode plan (ring lengths) and file paths
PRIVATE_CONFIG_KEYS = ("ring_length_m", "max_ring_length_m", "drivers_csv", "av_drivers_csv", "mapping_path")


class InvalidAction(GsomError):
    """The controller returned something that is not an action of the expected shape."""


class UserCodeError(Exception):
    """An exception (any ``BaseException``) raised inside the user's code; ``where`` says which call."""

    def __init__(self, err: BaseException, where: str):
        super().__init__(f"{type(err).__name__} in {where}: {err}")
        self.err, self.where = err, where


def public_config(env_config: dict) -> dict:
    """The env config without :data:`PRIVATE_CONFIG_KEYS` (what a controller's constructor gets)."""
    return {k: v for k, v in dict(env_config).items() if k not in PRIVATE_CONFIG_KEYS}


def _guarded(fn: Callable[..., Any], where: str) -> Callable[..., Any]:
    def call(*args):
        try:
            return fn(*args)
        except BaseException as err:  # noqa: BLE001 - everything the user's code raises, exits included
            raise UserCodeError(err, where) from None

    return call


class PythonPolicy:
    """A user's ``obs -> action`` function (or an object's ``act``) as a batched policy."""

    def __init__(self, fn, slots: int, reset=None, name: str = "python policy"):
        self.fn, self.slots, self._reset, self.name = fn, int(slots), reset, name
        self.batched: bool | None = None

    @property
    def stateful(self) -> bool:
        return self._reset is not None

    def reset(self, mask=None):
        if self._reset is not None:
            try:
                self._reset(mask)
            except TypeError:
                self._reset()

    def _check(self, a, want):
        try:
            a = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidAction(
                f"{self.name} returned a non-numeric action ({type(a).__name__}); expected numbers of shape {want}"
            ) from None
        if a.size == int(np.prod(want)):
            return a.reshape(want)
        raise InvalidAction(f"{self.name} returned an action of shape {a.shape}; expected {want}")

    def __call__(self, obs):
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        n = o.shape[0]
        if self.batched is None:
            try:
                out = np.asarray(self.fn(o), dtype=np.float64)
                self.batched = out.shape in ((n, self.slots),) + (((n,),) if self.slots == 1 else ())
            except Exception:  # noqa: BLE001 - a function written for one observation
                self.batched = False
        if self.batched:
            act = self._check(self.fn(o), (n, self.slots))
        else:
            act = np.stack([self._check(self.fn(row), (self.slots,)) for row in o])
        return act[0].astype(np.float32) if single else act.astype(np.float32)


def _module_from_file(spec: str, path: Path):
    module_spec = importlib.util.spec_from_file_location(path.stem, path)
    if module_spec is None or module_spec.loader is None:
        raise GsomError(f"policy {spec!r}: {path} cannot be imported as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def import_callable(spec: str, *, guard: bool = False) -> Callable[..., Any]:
    """The callable named by ``module:callable`` or ``path/to/file.py:callable`` (imports it)."""
    mod_name, _, attr = spec.rpartition(":")
    if not mod_name or not attr:
        raise GsomError(f"policy {spec!r}: write module:callable (e.g. mypkg.controllers:Damper)")
    is_file = mod_name.endswith(".py") or "/" in mod_name
    if is_file and not Path(mod_name).exists():
        raise GsomError(f"policy {spec!r}: no such file {mod_name}")
    try:
        module = _module_from_file(spec, Path(mod_name)) if is_file else importlib.import_module(mod_name)
    except GsomError:
        raise
    except BaseException as err:  # noqa: BLE001 - the user's module failed to import (or exited)
        if guard:
            raise UserCodeError(err, f"importing {mod_name}") from None
        raise GsomError(f"policy {spec!r}: importing {mod_name} failed ({type(err).__name__}: {err})") from None
    obj = getattr(module, attr, None)
    if obj is None:
        raise GsomError(f"policy {spec!r}: {mod_name} has no attribute {attr!r}")
    if not callable(obj):
        raise GsomError(f"policy {spec!r}: {attr} is not callable")
    return obj


def make_python_policy(spec: str, env_config: dict, slots: int, *, guard: bool = False) -> PythonPolicy:
    """:class:`PythonPolicy` for ``spec``; the constructor of a class gets :func:`public_config`."""
    obj = import_callable(spec, guard=guard)
    wrap = (lambda f, where: _guarded(f, where)) if guard else (lambda f, where: f)
    if inspect.isclass(obj):
        try:
            params = [
                p
                for p in inspect.signature(obj).parameters.values()
                if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
            ]
        except (TypeError, ValueError):
            params = []
        make = wrap(obj, f"{obj.__name__}()")
        inst = make(public_config(env_config)) if params else make()
        fn = getattr(inst, "act", None) or inst
        if not callable(fn):
            raise GsomError(f"policy {spec!r}: the class needs an act(obs) method")
        reset = getattr(inst, "reset", None)
        if reset is None:
            return PythonPolicy(wrap(fn, "act()"), slots, None, spec)

        def reset_fn(mask=None):  # reset(mask), or reset() for one that takes no argument
            try:
                reset(mask)
            except TypeError:
                reset()

        return PythonPolicy(wrap(fn, "act()"), slots, wrap(reset_fn, "reset()"), spec)
    return PythonPolicy(wrap(obj, f"{getattr(obj, '__name__', 'the controller')}()"), slots, None, spec)
