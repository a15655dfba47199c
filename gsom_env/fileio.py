"""Safe file handling: atomic writes, outputs that never overwrite inputs, readable inputs.

Every output of gsom_env is written to a temporary file in the destination folder and moved into
place with ``os.replace`` only once it is complete, so an interrupted or failing run leaves
either the old file or the new one, never a truncated file that still parses.

    with atomic_path("cells.csv") as tmp:   # a temporary path with the same suffix
        df.to_csv(tmp)                      # any library that writes to a path
    write_json_atomic("out.json", obj)

:func:`guard_outputs` refuses, before anything is written, an output that resolves to one of
the inputs (the same file through another spelling, a symlink or a hard link).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import FileFormatError, OutputError

__all__ = [
    "atomic_path",
    "atomic_open",
    "write_text_atomic",
    "write_bytes_atomic",
    "write_json_atomic",
    "guard_outputs",
    "require_file",
    "require_dir_or_new",
    "same_file",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _suffix(path: Path) -> str:
    return "".join(path.suffixes[-2:]) if path.name.endswith((".csv.gz", ".tar.gz")) else path.suffix


@contextmanager
def atomic_path(path, *, mkdir: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); on success move it to ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"output {path} is a directory; give a file name")
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{_suffix(path)}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if not tmp_path.exists():
            raise OutputError(f"nothing was written to {path}")
        # the permissions a plain open() would give (mkstemp makes the file private)
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_umask()
        os.chmod(tmp_path, mode)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """``open`` for writing, atomically (see :func:`atomic_path`); data is flushed to disk."""
    if not any(m in mode for m in "wx"):
        raise ValueError("atomic_open is for writing ('w' or 'wb')")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_text_atomic(path, text: str) -> Path:
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)


def write_bytes_atomic(path, data: bytes) -> Path:
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_json_atomic(path, obj, **kwargs) -> Path:
    kwargs.setdefault("indent", 2)
    return write_text_atomic(path, json.dumps(obj, **kwargs) + "\n")


def same_file(a, b) -> bool:
    """True when two paths name the same file (resolved path, or the same inode)."""
    a, b = Path(a), Path(b)
    try:
        if a.resolve() == b.resolve():
            return True
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def guard_outputs(outputs: Iterable, inputs: Iterable) -> None:
    """Refuse (before anything is written) an output that is one of the inputs, or a folder
    output that is an input file. ``None`` entries are ignored."""
    ins = [Path(p) for p in inputs if p is not None]
    for out in (Path(p) for p in outputs if p is not None):
        for src in ins:
            if same_file(out, src):
                raise OutputError(
                    f"output {out} is the input {src}: refusing to overwrite an input; choose another output path"
                )


def require_file(path, what: str = "input file") -> Path:
    """``path`` as a Path if it is an existing, readable regular file; else a clear error."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what} {p} does not exist")
    if p.is_dir():
        raise FileFormatError(f"{what} {p} is a directory; give a file")
    if not os.access(p, os.R_OK):
        raise FileFormatError(f"{what} {p} is not readable (permissions)")
    return p


def require_dir_or_new(path, what: str = "output folder") -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what} {p} exists and is a file; give a folder")
    return p
