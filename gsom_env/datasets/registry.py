"""The data registry: where each public dataset comes from, its files' SHA-256, and where it lives.

    gsom-env data list                         # datasets, source, size, whether present here
    gsom-env data fetch openacc_astazero_pairs [--dest DIR]

Data folder: ``$GSOM_ENV_DATA`` if set, else the user cache folder
``pooch.os_cache("gsom_env")`` (``~/.cache/gsom_env`` on Linux). Dataset NAME lives in
``<data folder>/NAME/`` with the upstream file layout; the loaders of :mod:`gsom_env.datasets`
read from there (or from an explicit ``data_dir``).

Every file is downloaded from ``raw.githubusercontent.com`` at the upstream commit named below
(the repository's snapshot at that commit), checked against its SHA-256 (pooch), and kept;
fetching again skips files already present with the right hash. The upstream repositories state
no license for the data (see each dataset's ``terms``): cite the original authors.

Datasets (name: upstream repository @ commit; what):

- ``openacc_astazero_pairs``: TeRyZh/Segment-based-Calibration-of-Car-Following-Dynamics @ 89f4f0c;
  OpenACC AstaZero, 4 five-car platoons (2 human, 2 ACC), 10 Hz, 16 leader-follower pairs
- ``ngsim_i80_cf_pairs``: same @ 89f4f0c; NGSIM I-80, 120 car-following pairs (feet), 10 Hz
- ``cats_acc_tampa``: CATS-Lab/Filed-Experiment-Data-ACC_Data @ c680d56; CATS Tampa ACC platoons
  (GPS, 10 Hz) and 2-car ACC runs (1 Hz)
- ``ring_stern2018_arizona_expA``: georgegunter/Car-Following-Stability-Analysis @ e580e59; Arizona
  ring experiment A, 20 vehicles, 30 Hz
- ``ngsim_i80_coifman_li_2017``: hchen549/CAVH @ 3527b73; NGSIM I-80 4:00-4:15 pm as re-extracted by
  Coifman & Li (2017), NGSIM columns

Tests never use the network: :func:`fetch` takes a ``registry`` (e.g. ``file://`` URLs to local
files, served by :func:`file_downloader`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, unquote, urlparse

from ..errors import GsomError
from ._registry_files import FILES

__all__ = [
    "Dataset",
    "RemoteFile",
    "DATASETS",
    "data_dir",
    "dataset_dir",
    "fetch",
    "dataset_status",
    "file_downloader",
    "sha256_of",
    "ENV_VAR",
]

ENV_VAR = "GSOM_ENV_DATA"


@dataclass(frozen=True)
class RemoteFile:
    """One file of a dataset: its path inside the dataset folder, URL, SHA-256 and size (bytes)."""

    path: str
    url: str
    sha256: str
    size: int


@dataclass(frozen=True)
class Dataset:
    name: str
    title: str
    repo: str
    commit: str
    upstream_dir: str
    loader: str
    terms: str
    files: tuple[RemoteFile, ...]

    @property
    def size(self) -> int:
        return sum(f.size for f in self.files)

    @property
    def source(self) -> str:
        return f"https://github.com/{self.repo}/tree/{self.commit}/{self.upstream_dir}".rstrip("/")


def _dataset(name, title, repo, commit, upstream_dir, loader, terms) -> Dataset:
    base = f"https://raw.githubusercontent.com/{repo}/{commit}/"
    files = tuple(RemoteFile(p, base + quote(upstream_dir + p), h, n) for p, h, n in FILES[name])
    return Dataset(name, title, repo, commit, upstream_dir, loader, terms, files)


_NO_LICENSE = "no license stated upstream; cite the original authors (see the dataset's upstream README)"
DATASETS: dict[str, Dataset] = {
    d.name: d
    for d in (
        _dataset(
            "openacc_astazero_pairs",
            "OpenACC AstaZero platoons as leader-follower pairs (SI, 10 Hz)",
            "TeRyZh/Segment-based-Calibration-of-Car-Following-Dynamics",
            "89f4f0c2fc4bfe1d975c70c7ce681d080a16f19c",
            "oa_cf_pairs/",
            "load_openacc",
            "OpenACC (Makridis et al. 2021, TR-C 125:103047), JRC; " + _NO_LICENSE,
        ),
        _dataset(
            "ngsim_i80_cf_pairs",
            "NGSIM I-80 car-following pairs (feet, 10 Hz)",
            "TeRyZh/Segment-based-Calibration-of-Car-Following-Dynamics",
            "89f4f0c2fc4bfe1d975c70c7ce681d080a16f19c",
            "cf_ngsim_I80/",
            "load_ngsim_pairs",
            "NGSIM (US DOT / FHWA); " + _NO_LICENSE,
        ),
        _dataset(
            "cats_acc_tampa",
            "CATS Lab ACC field data, Tampa: GPS platoons (10 Hz) and 2-car runs (1 Hz)",
            "CATS-Lab/Filed-Experiment-Data-ACC_Data",
            "c680d560976a5b78afe485e54416730e97d3a5cb",
            "",
            "load_cats",
            "cite Shi & Li (2021), TR-C, doi:10.1016/j.trc.2021.103134; " + _NO_LICENSE,
        ),
        _dataset(
            "ring_stern2018_arizona_expA",
            "Arizona ring experiment A (20 vehicles, 30 Hz)",
            "georgegunter/Car-Following-Stability-Analysis",
            "e580e59f502c7133de6229c3a40e15ccf0884336",
            "Stability Anbalysis/ARED Data - Experiment A/",
            "load_arizona_ring",
            "Stern et al. (2018), TR-C 89:205-221 (inferred origin); " + _NO_LICENSE,
        ),
        _dataset(
            "ngsim_i80_coifman_li_2017",
            "NGSIM I-80 4:00-4:15 pm re-extracted by Coifman & Li (2017)",
            "hchen549/CAVH",
            "3527b734f7371ad6668ff215e92ccdbc05a83e2d",
            "data/",
            "import_ngsim",
            "cite Coifman & Li (2017), TR-B 105:362-377; NGSIM (US DOT / FHWA); " + _NO_LICENSE,
        ),
    )
}


def data_dir() -> Path:
    """The data folder: ``$GSOM_ENV_DATA``, else ``pooch.os_cache("gsom_env")``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    import pooch

    return Path(pooch.os_cache("gsom_env"))


def _get(name: str, registry: dict | None = None) -> Dataset:
    reg = DATASETS if registry is None else registry
    if name not in reg:
        raise GsomError(f"unknown dataset {name!r}; known: {', '.join(reg)} (see `gsom-env data list`)")
    return reg[name]


def dataset_dir(name: str, base: Path | str | None = None) -> Path:
    """The folder of dataset ``name`` under ``base`` (default :func:`data_dir`), which must exist;
    otherwise a :class:`FileNotFoundError` saying how to get it."""
    ds = _get(name)
    root = Path(base) if base is not None else data_dir()
    folder = root / name
    if not folder.is_dir():
        raise FileNotFoundError(
            f"{ds.title}: {folder} not found. Get it with `gsom-env data fetch {name}` (downloads "
            f"{ds.size / 1e6:.0f} MB from {ds.source}), or set {ENV_VAR} to a folder that holds {name}/, "
            "or pass data_dir="
        )
    return folder


def sha256_of(path: Path) -> str:
    """SHA-256 of a file; of its decompressed content for a ``.gz`` copy of a registered file."""
    import gzip

    h = hashlib.sha256()
    opener = gzip.open if Path(path).suffix == ".gz" else open
    with opener(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _local(folder: Path, f: RemoteFile) -> Path | None:
    for cand in (folder / f.path, folder / (f.path + ".gz")):  # fetched copy, or a gzipped one
        if cand.is_file():
            return cand
    return None


def _stored_size(path: Path) -> int:
    """Size of the content of ``path``: of the file, or for a ``.gz`` copy the uncompressed size
    the gzip trailer records (modulo 2^32, read without decompressing)."""
    if path.suffix != ".gz":
        return path.stat().st_size
    with open(path, "rb") as fh:
        fh.seek(-4, os.SEEK_END)
        return int.from_bytes(fh.read(4), "little")


def _size_ok(path: Path, f: RemoteFile) -> bool:
    try:
        size = _stored_size(path)
    except OSError:
        return False
    return size == (f.size % 2**32 if path.suffix == ".gz" else f.size)


def dataset_status(
    name: str, base: Path | str | None = None, *, verify: bool = False, registry: dict | None = None
) -> dict:
    """Which files of ``name`` are here under ``base`` (as fetched, or gzip-compressed).

    ``present``: files with the registered size (a truncated or otherwise damaged copy is not
    present: it is listed in ``corrupt`` with the reason); with ``verify`` also the registered
    SHA-256 (``verified``; a wrong hash is ``corrupt`` too). ``missing``: files not here at all."""
    ds = _get(name, registry)
    folder = (Path(base) if base is not None else data_dir()) / name
    found = [(f, p) for f in ds.files if (p := _local(folder, f)) is not None]
    sized = [(f, p) for f, p in found if _size_ok(p, f)]
    corrupt = [
        {"file": f.path, "reason": f"size {_stored_size(p)} B, registered {f.size} B"}
        for f, p in found
        if not _size_ok(p, f)
    ]
    out = {
        "name": name,
        "folder": str(folder),
        "files": len(ds.files),
        "present": len(sized),
        "missing": len(ds.files) - len(found),
    }
    if verify:
        good = 0
        for f, p in sized:
            if sha256_of(p) == f.sha256:
                good += 1
            else:
                corrupt.append({"file": f.path, "reason": "SHA-256 differs from the registered one"})
        out["verified"] = good
        out["present"] = good
    out["corrupt"] = corrupt
    return out


def file_downloader(url: str, output_file, pooch_obj=None) -> None:
    """A pooch downloader for ``file://`` URLs (local mirrors, tests): copies the file."""
    src = Path(unquote(urlparse(url).path))
    if not src.is_file():
        raise FileNotFoundError(f"{url}: no such local file")
    if hasattr(output_file, "write"):
        with open(src, "rb") as fh:
            shutil.copyfileobj(fh, output_file)
    else:
        shutil.copyfile(src, output_file)


def fetch(
    name: str, dest: Path | str | None = None, *, registry: dict | None = None, progress: bool = False, downloader=None
) -> Path:
    """Download dataset ``name`` into ``dest/name`` (default :func:`data_dir`), checking every
    file's SHA-256; files already present with the right hash are kept. Returns the folder."""
    import pooch

    ds = _get(name, registry)
    root = Path(dest) if dest is not None else data_dir()
    folder = root / name
    folder.mkdir(parents=True, exist_ok=True)
    log = pooch.get_logger()
    level = log.level
    log.setLevel("WARNING")  # its "Downloading data from ..." lines: the progress bar says it, an error says more
    try:
        _fetch_files(ds, folder, progress, downloader)
    finally:
        log.setLevel(level)
    return folder


def _fetch_files(ds: Dataset, folder: Path, progress: bool, downloader) -> None:
    import pooch

    name = ds.name
    for f in ds.files:
        target = folder / f.path
        dl = downloader or (file_downloader if f.url.startswith("file://") else None)
        try:
            pooch.retrieve(
                f.url,
                known_hash=f"sha256:{f.sha256}",
                fname=target.name,
                path=target.parent,
                downloader=dl,
                progressbar=progress,
            )
        except ValueError as err:  # pooch: hash mismatch (the partial download is removed by pooch)
            raise GsomError(
                f"{name}/{f.path}: {err}; the download is not the registered file. Retry, or report "
                f"it if {f.url} changed"
            ) from None
        except Exception as err:  # noqa: BLE001 - any network failure: say what to do instead
            raise GsomError(_download_failed(ds, folder, f, err)) from None


def _download_failed(ds: Dataset, folder: Path, f: RemoteFile, err: BaseException) -> str:
    text = " ".join(str(err).split())
    offline = any(
        k in text.lower()
        for k in ("resolve", "name or service", "temporary failure", "connection", "network", "timed out", "offline")
    )
    why = "offline? (the name of the server could not be resolved or reached)" if offline else "the download failed"
    return (
        f"{ds.name}/{f.path}: could not download {f.url}: {why} ({type(err).__name__}: {text[:160]}). Files already "
        f"here are kept. To place the files by hand: download them from {ds.source} (commit {ds.commit[:7]}) on a "
        f"machine that is online and copy them into {folder}/ keeping the upstream layout (this one is "
        f"{folder / f.path}; gzip-compressed copies NAME.gz are accepted), then check them with "
        "`gsom-env data list --verify`"
    )


def _table(name: str, folder: Path) -> str:
    lines = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != "SOURCE.md":
            lines.append(f"({p.relative_to(folder).as_posix()!r}, {sha256_of(p)!r}, {p.stat().st_size}),")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - maintainer tool
    import sys

    if len(sys.argv) == 4 and sys.argv[1] == "--table":
        print(_table(sys.argv[2], Path(sys.argv[3])))
    else:
        print("usage: python -m gsom_env.datasets.registry --table NAME DIR")
