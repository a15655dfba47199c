"""``gsom-env data``: the public datasets of the registry, where they come from, and fetching them;
``list`` also shows the calibrated driver populations shipped with the package (:mod:`gsom_env.populations`).

    gsom-env data list [--verify]
    gsom-env data fetch NAME [--dest DIR]

The data folder is ``$GSOM_ENV_DATA``, else the user cache (``~/.cache/gsom_env`` on Linux);
``--dest`` fetches elsewhere (then point ``GSOM_ENV_DATA`` or ``--data-dir`` there). See
:mod:`gsom_env.datasets.registry` and ``docs/data.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import command


def _args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="data_command", required=True, metavar="ACTION", parser_class=type(p))
    ls = sub.add_parser("list", help="the registered datasets: source, size, and whether they are here")
    ls.prog = "gsom-env data list"
    ls.add_argument(
        "--verify",
        action="store_true",
        help="also check the SHA-256 of the files (sizes are always checked: a damaged copy is not present)",
    )
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    fe = sub.add_parser("fetch", help="download a dataset (checked against its SHA-256) into the data folder")
    fe.prog = "gsom-env data fetch"
    fe.add_argument("name", help="dataset name (see `gsom-env data list`)")
    fe.add_argument("--dest", type=Path, default=None, help="folder to put NAME/ in (default: the data folder)")


@command("data", "list and fetch the public datasets (source URLs, SHA-256 checks)", _args)
def _data(a: argparse.Namespace) -> int:
    from ..datasets.registry import DATASETS, ENV_VAR, data_dir, dataset_status, fetch

    if a.data_command == "fetch":
        from ..fileio import require_dir_or_new

        if a.dest is not None:
            require_dir_or_new(a.dest, "--dest")
        folder = fetch(a.name, a.dest, progress=True)
        st = dataset_status(a.name, folder.parent, verify=False)
        print(
            json.dumps(
                {
                    "dataset": a.name,
                    "folder": str(folder),
                    "files": st["files"],
                    "present": st["present"],
                    "use": f"set {ENV_VAR}={folder.parent}" if a.dest is not None else "found by default",
                }
            )
        )
        return 0
    rows = []
    for name, ds in DATASETS.items():
        st = dataset_status(name, verify=a.verify)
        rows.append(
            {
                "name": name,
                "title": ds.title,
                "source": ds.source,
                "files": len(ds.files),
                "size_mb": round(ds.size / 1e6, 1),
                "present": st["present"],
                "missing": st["missing"],
                "corrupt": st["corrupt"],
                **({"verified": st["verified"]} if a.verify else {}),
                "terms": ds.terms,
            }
        )
    from ..populations import list_populations, population_info

    pops = [
        {"name": n, "title": i["title"], "rows": i["summary"]["rows"], "ok": i["summary"]["ok"], "use": i["use"]}
        for n in list_populations()
        for i in [population_info(n)]
    ]
    if a.json:
        print(json.dumps({"data_dir": str(data_dir()), "datasets": rows, "populations": pops}, indent=1))
        return 0
    print(f"data folder: {data_dir()} (set {ENV_VAR} to change it)")
    w = max(len(r["name"]) for r in rows)
    for r in rows:
        here = f"{r['present']}/{r['files']} files here" + (" (SHA-256 verified)" if a.verify else "")
        print(f"{r['name']:<{w}}  {r['size_mb']:>6.1f} MB  {here:<22}  {r['title']}")
        print(f"{'':<{w}}  source: {r['source']}")
        if r["corrupt"]:
            c = r["corrupt"]
            print(
                f"{'':<{w}}  CORRUPT: {len(c)} file(s), e.g. {c[0]['file']} ({c[0]['reason']}); fetch again with "
                f"`gsom-env data fetch {r['name']}`"
            )
    print("fetch one with: gsom-env data fetch NAME [--dest DIR]")
    print("calibrated driver populations shipped with the package (no download; give the name as a drivers table):")
    w = max((len(p["name"]) for p in pops), default=0)
    for p in pops:
        print(f"{p['name']:<{w}}  {p['ok']:>4} ok of {p['rows']:<4} {p['title']}")
    return 0
