"""Safe file handling: atomic writes, outputs that never overwrite inputs, readable inputs.

Every output of gsom_env is written to a temporary file in the destination folder and moved into
place with ``os.replace`` only once it is complete, so an interrupted or failing run leaves
either the old file or the new one, never a truncated file that still parses.

    with atomic_path("cells.csv") as tmp:   # a temporary path with the same suffix
        df.to_csv(tmp)                      # any library that writes to a path
    write_json_atomic("out.json", obj)

Temporary files are hidden and named ``.{stem}.gsomtmp-{host}-{pid}-{random}{suffix}`` (host: 8
hex digits of a hash of the host name; pid: the writing process), e.g.
``.cells.gsomtmp-1a2b3c4d-4242-k3j4h5g6.csv``. One that fails is removed at once; one whose writer
was killed (no chance to clean up) is swept by the next atomic write into the same folder
(:func:`sweep_temporaries`): a file matching exactly that pattern is removed when its writer is
no longer running on this host, or when it is older than ``STALE_TEMP_S`` (a day; writers on other
hosts of a shared folder). Temporary files of gsom_env before this naming
(``.{stem}.{8 characters}.tmp{suffix}``) are removed when older than a day. Nothing else is ever
deleted.

:func:`guard_outputs` refuses, before anything is written, an output that resolves to one of
the inputs (the same file through another spelling, a symlink or a hard link).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import socket
import time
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
    "sweep_temporaries",
    "TEMP_PATTERN",
    "STALE_TEMP_S",
]

STALE_TEMP_S = 86400.0
TEMP_MARK = "gsomtmp"
TEMP_PATTERN = re.compile(r"^\..+\.gsomtmp-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[a-z0-9]{8}(\.[A-Za-z0-9_-]+){0,2}$")
_LEGACY_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\.[A-Za-z0-9_-]+){0,2}$")


def _host() -> str:
    return hashlib.blake2b(socket.gethostname().encode(), digest_size=4).hexdigest()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # exists (another user's) or cannot tell: keep it
    return True


def sweep_temporaries(folder) -> list[Path]:
    """Remove the atomic writers' leftovers in ``folder`` (module doc: the exact pattern, a dead
    writer on this host or older than ``STALE_TEMP_S``); returns what was removed."""
    removed: list[Path] = []
    host = _host()
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not e.name.startswith(".") or not e.is_file(follow_symlinks=False):
            continue
        m = TEMP_PATTERN.match(e.name)
        legacy = m is None and _LEGACY_PATTERN.match(e.name) is not None
        if m is None and not legacy:
            continue
        try:
            age = now - e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        stale = age > STALE_TEMP_S
        dead = (
            m is not None
            and m.group("host") == host
            and int(m.group("pid")) != os.getpid()
            and not _running(int(m.group("pid")))
        )
        if stale or dead:
            try:
                os.unlink(e.path)
                removed.append(Path(e.path))
            except OSError:
                pass
    return removed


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
    sweep_temporaries(path.parent)
    stem = path.name[: -len(_suffix(path))] if _suffix(path) else path.name
    alphabet = "abcdefghijklmnopqrstuvwxyz0123456789"
    while True:
        token = "".join(secrets.choice(alphabet) for _ in range(8))
        tmp_path = path.parent / f".{stem}.{TEMP_MARK}-{_host()}-{os.getpid()}-{token}{_suffix(path)}"
        try:
            fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            break
        except FileExistsError:
            continue
    os.close(fd)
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
