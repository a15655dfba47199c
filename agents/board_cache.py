"""The leaderboard's evaluation cache: keyed by content, verified on every read.

An entry is cached under ``out/.cache/<protocol>/<code hash>/<task>-<name>-<digest>.json``;
the digest is the SHA-256 of its **key** (:func:`cache_key`): protocol version, code hash (the
package sources, :func:`code_hash`), task, name, the policy spec, the **content hash** of what
was submitted (:func:`content_hash`), the seeds, ring lengths, forced config and the isolated
controller's time limits. Content hash:

- a built-in controller: ``builtin`` (its code is in the code hash);
- a trained policy folder (or the folder of an SB3 ``model.zip`` or an RLlib output): every
  file under it;
- a Python controller: every file under its source folder: the folder of a ``file.py:callable``
  spec; for ``module:callable`` the top-level package's folder, or, for a top-level single-file
  module, the folder holding it (found on ``sys.path`` without importing anything).

Hidden files and folders, ``__pycache__`` and the leaderboard's own output folder are skipped.
A source tree of more than :data:`MAX_FILES` files or :data:`MAX_BYTES` bytes, or a spec whose
source cannot be found, is not cached (evaluated every time).

**Verification**: every cache file carries an HMAC-SHA256 over its key and entry, with a
32-byte key kept outside the output folder (``$GSOM_ENV_CACHE_KEY``, else
``<user cache>/gsom_env/leaderboard-cache.key``, created 0600 on first use). A cache file whose
HMAC does not match (edited by hand, written by another machine or an older version) is not
used: the entry is evaluated again and the file rewritten. This guards against edited and
copied cache files, not against someone who can read the key. Errors are never cached.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import sys
from pathlib import Path

from gsom_env.errors import GsomError
from gsom_env.fileio import write_json_atomic

__all__ = ["code_hash", "content_hash", "cache_key", "CacheStore", "key_path", "MAX_FILES", "MAX_BYTES"]

MAX_FILES = 10_000
MAX_BYTES = 512 * 2**20
_ROOT = Path(__file__).resolve().parents[1]
_KEY_ENV = "GSOM_ENV_CACHE_KEY"


def code_hash() -> str:
    """SHA-256 (12 hex) of the package sources (gsom_env/ and agents/ .py files)."""
    h = hashlib.sha256()
    for pkg in ("gsom_env", "agents"):
        for p in sorted((_ROOT / pkg).rglob("*.py")):
            h.update(str(p.relative_to(_ROOT)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _tree_files(folder: Path, skip: tuple[Path, ...]) -> list[Path] | None:
    """Every regular file under ``folder`` (module doc's skips), or None past the limits."""
    files: list[Path] = []
    total = 0
    skip_r = tuple(s.resolve() for s in skip)
    for dirpath, dirnames, filenames in os.walk(folder):
        here = Path(dirpath)
        dirnames[:] = sorted(
            d for d in dirnames if not d.startswith(".") and d != "__pycache__" and (here / d).resolve() not in skip_r
        )
        for f in sorted(filenames):
            p = here / f
            if f.startswith(".") or not p.is_file():
                continue
            files.append(p)
            total += p.stat().st_size
            if len(files) > MAX_FILES or total > MAX_BYTES:
                return None
    return files


def _hash_tree(folders: list[Path], skip: tuple[Path, ...]) -> str | None:
    h = hashlib.sha256()
    for folder in folders:
        files = _tree_files(folder, skip)
        if files is None:
            return None
        for p in files:
            rel = str(p.relative_to(folder)).encode()
            data = p.read_bytes()
            h.update(len(rel).to_bytes(8, "little") + rel + len(data).to_bytes(8, "little"))
            h.update(data)
    return h.hexdigest()


def _python_sources(spec: str) -> list[Path] | None:
    """The source folder(s) of a Python controller spec (module doc), found without importing."""
    mod, _, _ = spec.rpartition(":")
    if mod.endswith(".py") or "/" in mod:
        p = Path(mod)
        return [p.resolve().parent] if p.is_file() else None
    top = mod.split(".")[0]
    namespace = []
    for entry in sys.path:
        if not isinstance(entry, str):
            continue
        base = Path(entry or ".")
        if (base / top / "__init__.py").is_file():
            return [(base / top).resolve()]
        if (base / f"{top}.py").is_file() or any(base.glob(f"{top}.*.so")):
            return [base.resolve()]
        if (base / top).is_dir():
            namespace.append((base / top).resolve())
    return namespace or None


def content_hash(target: str, kind: str, *, skip=()) -> str | None:
    """SHA-256 of what was submitted (module doc); None when it cannot be hashed (not cached)."""
    skip = tuple(Path(s) for s in skip)
    if kind in ("controller", "baseline"):
        return "builtin"
    if kind == "python":
        folders = _python_sources(target)
        return _hash_tree(folders, skip) if folders else None
    p = Path(target)
    folder = p if p.is_dir() else p.parent
    return _hash_tree([folder], skip) if folder.exists() else None


def cache_key(**fields) -> dict:
    """The key fields of a cache entry, JSON-normalised (module doc)."""
    return json.loads(json.dumps(fields, sort_keys=True, default=str))


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()


def key_path() -> Path:
    """Where the HMAC key lives: ``$GSOM_ENV_CACHE_KEY``, else the user cache folder."""
    env = os.environ.get(_KEY_ENV)
    if env:
        return Path(env).expanduser()
    import pooch

    return Path(pooch.os_cache("gsom_env")) / "leaderboard-cache.key"


def _secret() -> bytes:
    path = key_path()
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass  # another process made it meanwhile
        else:
            with os.fdopen(fd, "wb") as fh:
                fh.write(os.urandom(32))
    try:
        key = path.read_bytes()
    except OSError as err:
        raise GsomError(f"cache key {path} cannot be read ({err}); set ${_KEY_ENV} to a writable file path") from None
    if len(key) < 32:
        raise GsomError(f"cache key {path} is shorter than 32 bytes: delete it (a new one is made) or set ${_KEY_ENV}")
    return key


def _mac(key: dict, entry: dict) -> str:
    return hmac.new(_secret(), _canonical({"key": key, "entry": entry}), hashlib.sha256).hexdigest()


class CacheStore:
    """The verified cache in one folder (module doc)."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def path(self, key: dict) -> Path:
        digest = hashlib.sha256(_canonical(key)).hexdigest()[:16]
        return self.folder / f"{key['task']}-{key['name']}-{digest}.json"

    def get(self, key: dict, *, warn=print) -> dict | None:
        """The cached entry for ``key``, or None (missing, unreadable or failing its HMAC)."""
        path = self.path(key)
        if not path.exists():
            return None
        try:
            blob = json.loads(path.read_text())
            ok = (
                isinstance(blob, dict)
                and blob.get("key") == key
                and isinstance(blob.get("entry"), dict)
                and isinstance(blob.get("hmac"), str)
                and hmac.compare_digest(blob["hmac"], _mac(key, blob["entry"]))
            )
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            ok = False
        if not ok:
            warn(
                f"leaderboard cache: {path} fails its integrity check (edited, copied from another machine or "
                "written by another version): evaluating the entry again",
                file=sys.stderr,
            )
            return None
        return blob["entry"]

    def put(self, key: dict, entry: dict) -> Path:
        """Cache ``entry`` (never an error entry)."""
        if "error" in entry:
            raise ValueError("error entries are not cached")
        entry = json.loads(json.dumps(entry, default=str))
        return write_json_atomic(self.path(key), {"key": key, "entry": entry, "hmac": _mac(key, entry)})
