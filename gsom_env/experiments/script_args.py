"""Command-line arguments shared by the reproduction scripts (``scripts/reproduce_*.py``).

Data: ``--data-dir``, else ``$GSOM_ENV_DATA``, else the user cache where ``gsom-env data fetch
NAME`` puts dataset NAME; always passed on to the experiments explicitly. Outputs: ``--out DIR`` and ``--json OUT``, at least one; each defaults
from the other (``OUT`` = ``DIR/errors.json``, ``DIR`` = the folder of ``OUT``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_common_args", "default_data_dir", "resolve_common_args"]


def default_data_dir(script: str | Path | None = None) -> Path:
    """The data folder of ``gsom-env data fetch``: ``$GSOM_ENV_DATA``, else the user cache
    (``script``, the calling script's path, is accepted for the scripts' calls and not used)."""
    from ..datasets.base import default_data_dir as fetched

    return fetched()


def add_common_args(ap: argparse.ArgumentParser, default_json: str = "errors.json") -> None:
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: the folder of --json)")
    ap.add_argument(
        "--json", type=Path, default=None, dest="json_out", help=f"JSON results path (default: OUT/{default_json})"
    )
    ap.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        help="folder holding the datasets (default: $GSOM_ENV_DATA, else the folder `gsom-env data fetch` fills)",
    )


def resolve_common_args(
    ap: argparse.ArgumentParser, a: argparse.Namespace, script: str | Path, default_json: str = "errors.json"
) -> tuple[Path, Path, Path]:
    """(output folder, JSON path, data folder)."""
    if a.out is None and a.json_out is None:
        ap.error("give --out DIR or --json OUT (or both)")
    out = a.out if a.out is not None else a.json_out.parent
    json_out = a.json_out if a.json_out is not None else out / default_json
    return out, json_out, (a.data_dir or default_data_dir(script))
