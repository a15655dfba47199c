"""Saved artefacts that load without running code: tensors in safetensors, metadata in JSON.

A gsom_env artefact (learned FD, omega mapping, policy weights) is one ``.safetensors`` file:
named float arrays plus a JSON metadata block (``{"gsom_env": "<json>"}`` in the safetensors
header) that carries ``format`` (e.g. ``gsom_env.neural_fd/2``) and everything else needed to
rebuild the object. Reading it parses a length-prefixed JSON header and raw little-endian
arrays; nothing is unpickled.

Files in a pickled format (older gsom_env ``.pt`` files written with ``torch.save``, SB3
``model.zip``, ``vecnormalize.pkl``) can run arbitrary code when loaded. They are refused with
:class:`~gsom_env.errors.UnsafeFileError` unless the caller opts in (``trust_pickle=True``,
``--trust-pickle``); then a line on stderr says what is about to happen, and the restricted
``torch.load(weights_only=True)`` is tried before a full unpickle.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np

from .errors import FileFormatError, UnsafeFileError
from .fileio import atomic_path, require_file

__all__ = ["save_tensors", "load_tensors", "file_kind", "load_pickled", "warn_pickle", "PICKLE_KINDS"]

PICKLE_KINDS = ("torch-zip", "pickle")
_MAX_HEADER = 100_000_000


def file_kind(path) -> str:
    """``safetensors``, ``torch-zip`` (torch.save / SB3 zip), ``pickle``, ``json`` or ``unknown``."""
    p = require_file(path, "artefact")
    with open(p, "rb") as fh:
        head = fh.read(9)
    if len(head) >= 9:
        (n,) = struct.unpack("<Q", head[:8])
        if 2 <= n <= min(_MAX_HEADER, p.stat().st_size - 8) and head[8:9] == b"{":
            return "safetensors"
    if head[:4] == b"PK\x03\x04":
        return "torch-zip"
    if head[:1] == b"\x80":
        return "pickle"
    if head[:1] in (b"{", b"["):
        return "json"
    return "unknown"


def save_tensors(path, tensors: dict, meta: dict) -> Path:
    """Write ``tensors`` (name -> numpy array or torch tensor) and ``meta`` (JSON-able) atomically."""
    from safetensors.numpy import save_file

    arrays = {}
    for k, v in tensors.items():
        a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
        arrays[k] = np.ascontiguousarray(a)
    with atomic_path(path) as tmp:
        save_file(arrays, str(tmp), metadata={"gsom_env": json.dumps(meta)})
    return Path(path)


def load_tensors(
    path, *, formats: tuple[str, ...], what: str, trust_pickle: bool = False
) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, metadata) of a safetensors artefact whose ``format`` is one of ``formats``.

    A pickled file raises :class:`UnsafeFileError` (see module doc); ``trust_pickle`` is only
    forwarded so the message can say how to opt in where the caller supports legacy files."""
    p = require_file(path, what)
    kind = file_kind(p)
    if kind in PICKLE_KINDS:
        raise UnsafeFileError(
            f"{what} {p} is a pickled file ({kind}), e.g. one written by an older gsom_env: loading it would run any "
            "code it contains. Load it once with trust_pickle=True (CLI: --trust-pickle) if you trust its source, "
            "then save it again in the safe format (`gsom-env convert`)"
        )
    if kind != "safetensors":
        raise FileFormatError(
            f"{what} {p} is not a gsom_env artefact (expected a .safetensors file, found {kind} "
            "content); was it written by gsom_env?"
        )
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    try:
        arrays = load_file(str(p))
        with open(p, "rb") as fh:
            (n,) = struct.unpack("<Q", fh.read(8))
            header = json.loads(fh.read(n))
        meta = json.loads(header.get("__metadata__", {}).get("gsom_env", "null"))
    except (SafetensorError, ValueError, OSError, struct.error) as err:
        raise FileFormatError(f"{what} {p} is corrupt or truncated ({err}); write it again") from None
    if not isinstance(meta, dict) or meta.get("format") not in formats:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise FileFormatError(f"{what} {p} has format {fmt!r}; expected one of {list(formats)}")
    return arrays, meta


def warn_pickle(path, what: str) -> None:
    print(f"gsom-env: trust_pickle: unpickling {what} {path}; this runs any code the file carries", file=sys.stderr)


def load_pickled(path, *, what: str, trust_pickle: bool):
    """Load a pickled file only with the opt-in: restricted ``torch.load`` first, then full."""
    p = require_file(path, what)
    if not trust_pickle:
        raise UnsafeFileError(
            f"{what} {p} is a pickled file: loading it would run any code it contains; pass "
            "trust_pickle=True (CLI: --trust-pickle) only if you trust its source"
        )
    import torch

    warn_pickle(p, what)
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - not loadable with the restricted unpickler: the user opted in
        return torch.load(p, map_location="cpu", weights_only=False)
