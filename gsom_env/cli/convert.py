"""``gsom-env convert``: rewrite a pickled artefact (an older FD or omega-mapping ``.pt``, an SB3
``model.zip`` policy folder) in the safe format. Unpickling runs the file's code, so it needs
``--trust-pickle``; the output loads without it from then on."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command
from ._common import guard


def _convert_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="a .pt FD / omega-mapping file, an SB3 model.zip or a folder holding one")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output (.safetensors file, or a policy folder); default: next to the input",
    )
    p.add_argument("--kind", choices=["auto", "fd", "mapping", "policy"], default="auto")
    p.add_argument("--trust-pickle", action="store_true", help="required: unpickling runs the file's embedded code")


@command("convert", "rewrite a pickled FD, mapping or SB3 policy in the safe format", _convert_args)
def _convert(a: argparse.Namespace) -> int:
    from ..artifacts import PICKLE_KINDS, file_kind, load_pickled
    from ..errors import GsomError

    src = a.src
    if not src.exists():
        raise FileNotFoundError(f"{src} does not exist")
    kind = a.kind
    if kind == "auto":
        if src.is_dir() or src.suffix == ".zip":
            kind = "policy"
        else:
            if file_kind(src) not in PICKLE_KINDS:
                raise GsomError(f"{src} is not a pickled file ({file_kind(src)}): nothing to convert")
            blob = load_pickled(src, what="file", trust_pickle=a.trust_pickle)
            fmt = blob.get("format", "") if isinstance(blob, dict) else ""
            kind = "mapping" if "omega_mapping" in fmt else ("fd" if "_fd/" in fmt else None)
            if kind is None:
                raise GsomError(f"{src} is not a gsom_env FD or omega-mapping file (format {fmt!r})")
    if kind == "policy":
        from agents.policy_io import convert_sb3_folder

        out = a.out or (src if src.is_dir() else src.parent)
        folder = convert_sb3_folder(src, out, trust_pickle=a.trust_pickle)
        print(json.dumps({"converted": str(src), "out": str(folder), "kind": "policy"}))
        return 0
    out = a.out or src.with_suffix(".safetensors")
    guard([out], [src])
    if kind == "fd":
        from ..recon import fd as fdm

        fd = fdm.load(src, trust_pickle=a.trust_pickle)
        if isinstance(fd, fdm.NeuralFD):
            fd.save(out)
        else:
            fdm.save_analytic(fd, out)
    else:
        from ..recon.mapping import OmegaMapping

        OmegaMapping.load(src, trust_pickle=a.trust_pickle).save(out)
    print(json.dumps({"converted": str(src), "out": str(out), "kind": kind}))
    return 0
