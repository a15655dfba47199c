"""FD files: one safetensors file per FD (weights as tensors, everything else as JSON metadata).

Formats (the ``format`` key of the metadata):

- ``gsom_env.neural_fd/2``: tensors = the network's ``state_dict``; metadata = ``config``
  (:class:`NeuralFDConfig`), ``normalization`` and ``report``;
- ``gsom_env.analytic_fd/2``: no tensors; metadata = ``spec`` (kind and parameters).

Loading parses JSON and raw arrays only (:mod:`gsom_env.artifacts`), checks every field and the
network's shapes, and never unpickles. The pickled ``.pt`` files of gsom_env 0.1 (format ``/1``)
load only with ``trust_pickle=True``; ``gsom-env convert`` rewrites them in this format.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from ...artifacts import PICKLE_KINDS, file_kind, load_pickled, load_tensors, save_tensors
from ...errors import FileFormatError
from ...validate import integer, number
from .analytic import analytic_from_spec
from .neural import FitReport, NeuralFD, NeuralFDConfig, mlp

__all__ = ["save_neural", "save_analytic", "load", "NEURAL_FORMAT", "ANALYTIC_FORMAT"]

NEURAL_FORMAT = "gsom_env.neural_fd/2"
ANALYTIC_FORMAT = "gsom_env.analytic_fd/2"
_NORM_KEYS = ("rho_lo", "rho_hi", "rho_max", "v_scale", "omega_min", "omega_max")


def save_neural(fd: NeuralFD, path) -> Path:
    meta = {
        "format": NEURAL_FORMAT,
        "config": asdict(fd.config),
        "normalization": dict(fd.norm),
        "report": fd.report.as_dict(),
    }
    return save_tensors(path, dict(fd.model.state_dict()), meta)


def save_analytic(fd, path) -> Path:
    """Save an analytic FD in the same file format as the neural one (for ``gsom-env macro --fd``)."""
    return save_tensors(path, {}, {"format": ANALYTIC_FORMAT, "spec": fd.spec()})


def _config(raw, where) -> NeuralFDConfig:
    if not isinstance(raw, dict):
        raise FileFormatError(f"{where}: config must be an object")
    known = {f.name for f in fields(NeuralFDConfig)}
    cfg = NeuralFDConfig(**{k: v for k, v in raw.items() if k in known})
    integer(cfg.inputs, f"{where} config.inputs", lo=1, hi=2, error=FileFormatError)
    integer(cfg.hidden_layers, f"{where} config.hidden_layers", lo=1, hi=64, error=FileFormatError)
    integer(cfg.width, f"{where} config.width", lo=1, hi=4096, error=FileFormatError)
    return cfg


def _norm(raw, where) -> dict:
    if not isinstance(raw, dict) or any(k not in raw for k in _NORM_KEYS):
        raise FileFormatError(f"{where}: normalization must hold {list(_NORM_KEYS)}")
    n = {k: number(raw[k], f"{where} normalization.{k}", error=FileFormatError) for k in _NORM_KEYS}
    if not (n["rho_hi"] > n["rho_lo"] and n["v_scale"] > 0 and n["omega_max"] >= n["omega_min"]):
        raise FileFormatError(f"{where}: normalization ranges are empty or inverted: {n}")
    return n


def _neural(state: dict, meta: dict, where: str) -> NeuralFD:
    import torch

    cfg = _config(meta.get("config"), where)
    norm = _norm(meta.get("normalization"), where)
    model = mlp(cfg.inputs, cfg.hidden_layers, cfg.width)
    try:
        model.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in state.items()})
    except (RuntimeError, TypeError, ValueError) as err:
        raise FileFormatError(
            f"{where}: network weights do not match its config ({str(err).splitlines()[0]})"
        ) from None
    model.eval()
    rep = meta.get("report")
    if not isinstance(rep, dict):
        rep = {}
    report = FitReport(**{k: v for k, v in rep.items() if k in FitReport.__dataclass_fields__ and k != "loss_history"})
    return NeuralFD(model, cfg, norm, report)


def load(path, *, trust_pickle: bool = False):
    """Load an FD file (neural or analytic) and return the callable V(rho, omega)."""
    where = f"FD file {path}"
    if file_kind(path) in PICKLE_KINDS and trust_pickle:
        blob = load_pickled(path, what="FD file", trust_pickle=True)
        if not isinstance(blob, dict):
            raise FileFormatError(f"{where} is not a gsom_env FD file")
        fmt = blob.get("format")
        if fmt == "gsom_env.analytic_fd/1":
            return analytic_from_spec(blob.get("spec"), where)
        if fmt != "gsom_env.neural_fd/1":
            raise FileFormatError(f"{where} is not a gsom_env FD file (format {fmt!r})")
        state = {k: v.numpy() if hasattr(v, "numpy") else v for k, v in blob["state_dict"].items()}
        return _neural(state, blob, where)
    arrays, meta = load_tensors(path, formats=(NEURAL_FORMAT, ANALYTIC_FORMAT), what="FD file")
    if meta["format"] == ANALYTIC_FORMAT:
        return analytic_from_spec(meta.get("spec"), where)
    return _neural(arrays, meta, where)
