"""Submitted Python controllers run in a child process that sees only observations.

:class:`IsolatedPolicy` is what :func:`agents.policies.load_policy` returns for a
``module:callable`` / ``file.py:callable`` spec (unless ``isolate=False``): a policy
``obs (E, obs_dim) -> actions (E, slots)`` with ``reset(mask)`` whose controller lives in a
fresh Python process (``sys.executable``, started with ``subprocess``). Parent and child speak
a small length-prefixed protocol over two pipes; nothing is pickled either way:

    frame   = tag (4 bytes) + payload length (uint64, little endian) + payload
    array   = ndim (uint32) + shape (ndim x int64) + values (float64, little endian)
    parent -> child: INIT (JSON: spec, slots, the env config without ring lengths or paths
                     (:func:`agents.python_policy.public_config`), sys.path), RSET (the indices
                     of the envs whose episodes start; empty = all), ACT_ (the observation
                     batch), QUIT
    child -> parent: OK__ (JSON), ACTN (the action batch), ERR_ (one line: the cause)

What the child gets is the observation batch and the episode-start signal, nothing else: no
engine (the RingCore lives in the parent), no seeds, no ring lengths, no v*. The evaluation
also runs the episodes of an isolated policy in a batch order drawn from OS entropy for every
evaluation (:func:`batch_order`), so the row of an observation says nothing about which
protocol seed it comes from. Every env has its own random stream, so honest results do not
depend on that order (tests/agents/test_isolation.py checks it).

On Linux the child confines itself before importing the controller
(:func:`landlock_abi` > 0): ``PR_SET_NO_NEW_PRIVS`` and a Landlock domain that lets it write
only in its private temporary folder (``TMPDIR``, deleted afterwards) and ``/dev/null``, and,
as a process outside the parent's domain, neither ptrace it nor open its ``/proc/PID/mem``;
with Landlock ABI >= 6 it can neither signal processes outside its domain nor reach abstract
unix sockets. Reading files stays allowed (a controller may load its own data). Without
Landlock (another OS, an older kernel) the process boundary remains and the entry records
``landlock_abi: 0``; where the kernel has Landlock and the child cannot apply it, the controller
is not run (``load_error``), so the recorded ABI is what confined it.

**Limits** (:class:`TimeLimits`, defaults in brackets): loading the controller [60 s], one
policy call on the batch [2 s], and the controller's total time over the evaluation, the
episodes of which run side by side, so the time of one episode [600 s]. A controller that
raises, hangs, exits, dies, or returns a wrong shape, a non-number, NaN or inf becomes a
:class:`ControllerError` whose message starts with its cause:

- ``load_error: ...`` (import failed, no such attribute, the constructor raised);
- ``controller_error: ZeroDivisionError at step 12 (division by zero)``;
- ``exited: the controller called sys.exit(0) at step 3``, ``exited with code 3 at step 3``,
  ``exited: killed by signal 11 (SIGSEGV) at step 3``;
- ``timeout: 2 s per step exceeded at step 4`` (or ``per episode``, or ``to load``);
- ``invalid_action: NaN at step 7``, ``invalid_action: ... returned an action of shape (3,);
  expected (1,) at step 0``, ``invalid_action: ... a non-numeric action (str) ...``;
- ``protocol_error: ...`` (a malformed frame).

"step k" is the k-th policy call of the evaluation, from 0. The child is killed (its whole
process group) on any error and when the policy is closed or garbage-collected.
"""

from __future__ import annotations

import json
import os
import secrets
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import weakref
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NoReturn

import numpy as np

from gsom_env.errors import GsomError

__all__ = [
    "IsolatedPolicy",
    "TimeLimits",
    "ControllerError",
    "batch_order",
    "landlock_abi",
    "DEFAULT_LIMITS",
]

_HEADER = struct.Struct("<4sQ")
_MAX_TEXT = 8192  # the longest OK / ERR payload the parent accepts from the child
_ROOT = str(Path(__file__).resolve().parents[1])
_BOOT = (
    "import sys; sys.path.insert(0, sys.argv[3]); from agents.isolation import _child_main; "
    "_child_main(int(sys.argv[1]), int(sys.argv[2]))"
)


class ControllerError(GsomError):
    """An isolated controller failed; the message starts with the cause (module doc)."""


@dataclass(frozen=True)
class TimeLimits:
    """Wall-clock limits (s) on an isolated controller (module doc)."""

    step_s: float = 2.0
    episode_s: float = 600.0
    load_s: float = 60.0

    def __post_init__(self):
        from gsom_env.validate import number

        for k in ("step_s", "episode_s", "load_s"):
            object.__setattr__(self, k, number(getattr(self, k), f"time limit {k}", lo=0.0, lo_open=True, hi=1e6))

    def as_dict(self) -> dict:
        return asdict(self)


DEFAULT_LIMITS = TimeLimits()


def batch_order(n: int) -> list[int]:
    """A permutation of range(n) drawn from OS entropy (:mod:`secrets`): env row j of the batch
    runs protocol episode ``order[j]``."""
    order = list(range(int(n)))
    secrets.SystemRandom().shuffle(order)
    return order


# ---------------------------------------------------------------------------------------- framing
def _pack_array(a) -> bytes:
    a = np.ascontiguousarray(a, dtype="<f8")
    return struct.pack("<I", a.ndim) + struct.pack(f"<{a.ndim}q", *a.shape) + a.tobytes()


def _unpack_array(buf: bytes, max_ndim: int = 2) -> np.ndarray:
    if len(buf) < 4:
        raise ValueError("array frame shorter than its header")
    (ndim,) = struct.unpack_from("<I", buf, 0)
    if ndim > max_ndim:
        raise ValueError(f"array of {ndim} dimensions")
    head = 4 + 8 * ndim
    if len(buf) < head:
        raise ValueError("array frame shorter than its shape")
    shape = struct.unpack_from(f"<{ndim}q", buf, 4)
    if any(d < 0 for d in shape) or 8 * int(np.prod(shape, dtype=np.int64)) != len(buf) - head:
        raise ValueError(f"array frame of shape {shape} holds {len(buf) - head} bytes")
    return np.frombuffer(buf, dtype="<f8", offset=head).reshape(shape).astype(np.float64)


class _Timeout(Exception):
    pass


class _Closed(Exception):
    pass


def _read_exact_blocking(fd: int, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        b = os.read(fd, min(n - got, 1 << 20))
        if not b:
            raise EOFError
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def _write_blocking(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


# ---------------------------------------------------------------------------------------- sandbox
_LL_CREATE, _LL_ADD, _LL_RESTRICT = 444, 445, 446  # the same numbers on x86_64 and arm64


def landlock_abi() -> int:
    """The kernel's Landlock ABI version (0 when Landlock is unavailable or not Linux)."""
    if not sys.platform.startswith("linux"):
        return 0
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.syscall.restype = ctypes.c_long
        return max(int(libc.syscall(_LL_CREATE, None, ctypes.c_size_t(0), ctypes.c_uint32(1))), 0)
    except (OSError, AttributeError):
        return 0


def _confine(writable: str) -> int:
    """No new privileges; a Landlock domain allowing writes only under ``writable`` (module doc).
    Returns the Landlock ABI applied (0: none)."""
    if not sys.platform.startswith("linux"):
        return 0
    import ctypes

    abi = landlock_abi()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.syscall.restype = ctypes.c_long
    if libc.prctl(38, 1, 0, 0, 0) != 0 or abi < 1:  # PR_SET_NO_NEW_PRIVS
        return 0
    write_file, truncate = 1 << 1, (1 << 14 if abi >= 3 else 0)
    fs = write_file | truncate | sum(1 << b for b in (4, 5, 6, 7, 8, 9, 10, 11, 12)) | (1 << 13 if abi >= 2 else 0)
    scoped = 0b11 if abi >= 6 else 0  # abstract unix sockets, signals

    class Attr(ctypes.Structure):
        _fields_ = [("fs", ctypes.c_uint64), ("net", ctypes.c_uint64), ("scoped", ctypes.c_uint64)]

    class PathBeneath(ctypes.Structure):
        _pack_ = 1
        _fields_ = [("allowed", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]

    size = 8 if abi < 4 else (16 if abi < 6 else 24)
    ruleset = libc.syscall(_LL_CREATE, ctypes.byref(Attr(fs, 0, scoped)), ctypes.c_size_t(size), ctypes.c_uint32(0))
    if ruleset < 0:
        return 0
    try:
        for path, allowed in ((writable, fs), ("/dev/null", write_file | truncate)):
            fd = os.open(path, os.O_PATH | getattr(os, "O_CLOEXEC", 0))
            try:
                rule = PathBeneath(allowed, fd)
                if libc.syscall(
                    _LL_ADD, ctypes.c_int(ruleset), ctypes.c_int(1), ctypes.byref(rule), ctypes.c_uint32(0)
                ):
                    return 0
            finally:
                os.close(fd)
        if libc.syscall(_LL_RESTRICT, ctypes.c_int(ruleset), ctypes.c_uint32(0)) != 0:
            return 0
    finally:
        os.close(ruleset)
    return abi


# ------------------------------------------------------------------------------------------ child
def _describe(err: BaseException, step: int | None) -> str:
    from .python_policy import InvalidAction, UserCodeError

    at = "while loading" if step is None else f"at step {step}"
    if isinstance(err, UserCodeError):
        inner = err.err
        if isinstance(inner, SystemExit):
            return f"exited: the controller called sys.exit({inner.code!r}) {at}"
        text = " ".join(str(inner).split())[:300]
        kind = "load_error" if step is None else "controller_error"
        return f"{kind}: {type(inner).__name__} {at} in {err.where}" + (f" ({text})" if text else "")
    if isinstance(err, InvalidAction):
        return f"invalid_action: {' '.join(str(err).split())[:300]} {at}"
    kind = "load_error" if step is None else "controller_error"
    return f"{kind}: {' '.join(str(err).split())[:300] or type(err).__name__} {at}"


def _child_main(rfd: int, wfd: int) -> None:  # pragma: no cover - runs in the child process
    """The child: confine, load the controller, answer RSET / ACT_ until QUIT or EOF."""
    from .python_policy import make_python_policy

    applied = _confine(os.environ.get("TMPDIR", tempfile.gettempdir()))

    def send(tag: bytes, payload: bytes = b"") -> None:
        _write_blocking(wfd, _HEADER.pack(tag, len(payload)) + payload)

    def recv() -> tuple[bytes, bytes]:
        tag, n = _HEADER.unpack(_read_exact_blocking(rfd, _HEADER.size))
        return tag, _read_exact_blocking(rfd, n)

    try:
        tag, payload = recv()
    except EOFError:
        return
    available = landlock_abi()
    if available and applied != available:  # never run a controller less confined than the entry will record
        send(
            b"ERR_", f"load_error: the controller process could not confine itself (Landlock ABI {available})".encode()
        )
        return
    init = json.loads(payload)
    sys.path[:] = [p for p in init["sys_path"] if isinstance(p, str)]
    try:
        pol = make_python_policy(init["spec"], init["env_config"], int(init["slots"]), guard=True)
    except BaseException as err:  # noqa: BLE001 - reported to the parent
        send(b"ERR_", _describe(err, None).encode())
        return
    send(b"OK__", b"{}")
    step = 0
    while True:
        try:
            tag, payload = recv()
        except EOFError:
            return
        if tag == b"QUIT":
            return
        try:
            if tag == b"RSET":
                ids = _unpack_array(payload, 1).astype(np.int64) if payload else None
                pol.reset(ids)
                send(b"OK__", b"{}")
            elif tag == b"ACT_":
                act = pol(_unpack_array(payload, 2))
                send(b"ACTN", _pack_array(act))
                step += 1
            else:
                send(b"ERR_", f"protocol_error: unknown request {tag!r}".encode())
                return
        except BaseException as err:  # noqa: BLE001 - reported to the parent
            send(b"ERR_", _describe(err, step).encode())
            return


# ----------------------------------------------------------------------------------------- parent
def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the child's own session: it and what it started
        except (ProcessLookupError, PermissionError):
            proc.kill()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:  # pragma: no cover
        pass


def _cleanup(proc: subprocess.Popen, fds: list[int], tmp: str) -> None:
    if proc.poll() is None:
        try:
            os.write(fds[0], _HEADER.pack(b"QUIT", 0))
        except OSError:
            pass
        try:
            proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass
    _kill(proc)
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
    shutil.rmtree(tmp, ignore_errors=True)


class IsolatedPolicy:
    """A Python controller in its own process (module doc); same interface as the in-process
    :class:`agents.python_policy.PythonPolicy` and the same actions for an honest controller."""

    isolated = True
    stateful = True
    env_overrides: dict = {}

    def __init__(self, spec: str, env_config: dict, obs_dim: int, slots: int, *, limits: TimeLimits | None = None):
        from .python_policy import public_config

        self.spec, self.obs_dim, self.slots = spec, int(obs_dim), int(slots)
        self.limits = limits or DEFAULT_LIMITS
        self.step, self.used_s = 0, 0.0
        self.landlock_abi = landlock_abi()
        self._tmp = tempfile.mkdtemp(prefix="gsom_env_controller_")
        p2c_r, p2c_w = os.pipe()
        c2p_r, c2p_w = os.pipe()
        env = {
            **os.environ,
            "TMPDIR": self._tmp,
            "NUMBA_CACHE_DIR": os.path.join(self._tmp, "numba"),
            "MPLCONFIGDIR": os.path.join(self._tmp, "matplotlib"),
            "PYTHONDONTWRITEBYTECODE": "1",
        }
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", _BOOT, str(p2c_r), str(c2p_w), _ROOT],
                pass_fds=(p2c_r, c2p_w),
                stdin=subprocess.DEVNULL,
                stdout=2,  # the controller's prints go to stderr, never into a command's JSON output
                env=env,
                start_new_session=True,
            )
        except OSError as err:
            for fd in (p2c_r, p2c_w, c2p_r, c2p_w):
                os.close(fd)
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise ControllerError(f"load_error: could not start the controller process ({err})") from None
        os.close(p2c_r)
        os.close(c2p_w)
        self._w, self._r = p2c_w, c2p_r
        os.set_blocking(self._w, False)
        os.set_blocking(self._r, False)
        self._wpoll, self._rpoll = select.poll(), select.poll()
        self._wpoll.register(self._w, select.POLLOUT)
        self._rpoll.register(self._r, select.POLLIN)
        self._finalizer = weakref.finalize(self, _cleanup, self._proc, [self._w, self._r], self._tmp)
        init = {
            "spec": spec,
            "slots": self.slots,
            "env_config": json.loads(json.dumps(public_config(env_config), default=str)),
            "sys_path": [p for p in sys.path if isinstance(p, str)],
        }
        self._request(
            b"INIT",
            json.dumps(init).encode(),
            self.limits.load_s,
            f"timeout: {self.limits.load_s:g} s to load exceeded",
        )

    # -------------------------------------------------------------------------------- transport
    def _send(self, data: bytes, deadline: float) -> None:
        view = memoryview(data)
        while view:
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Timeout
            if not self._wpoll.poll(max(int(left * 1000), 1)):
                raise _Timeout
            try:
                view = view[os.write(self._w, view) :]
            except BlockingIOError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                raise _Closed from None

    def _recv_exact(self, n: int, deadline: float) -> bytes:
        chunks, got = [], 0
        while got < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Timeout
            if not self._rpoll.poll(max(int(left * 1000), 1)):
                raise _Timeout
            try:
                b = os.read(self._r, min(n - got, 1 << 20))
            except BlockingIOError:
                continue
            if not b:
                raise _Closed
            chunks.append(b)
            got += len(b)
        return b"".join(chunks)

    def _fail(self, cause: str) -> NoReturn:
        self.close()
        raise ControllerError(cause)

    def _exit_cause(self) -> str:
        try:
            rc = self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover - closed its pipe but still runs
            return f"protocol_error: the controller closed its pipe at step {self.step}"
        if rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = "unknown signal"
            return f"exited: killed by signal {-rc} ({name}) at step {self.step}"
        return f"exited with code {rc} at step {self.step}"

    def _request(self, tag: bytes, payload: bytes, limit_s: float, what: str, max_reply: int = _MAX_TEXT):
        if not self._finalizer.alive:
            raise ControllerError(f"protocol_error: the controller of {self.spec} was closed")
        t0 = time.monotonic()
        deadline = t0 + limit_s
        try:
            self._send(_HEADER.pack(tag, len(payload)) + payload, deadline)
            rtag, n = _HEADER.unpack(self._recv_exact(_HEADER.size, deadline))
            if n > max(max_reply, _MAX_TEXT):
                self._fail(f"protocol_error: a reply of {n} bytes at step {self.step}")
            body = self._recv_exact(n, deadline)
        except _Timeout:
            self._fail(what + ("" if tag == b"INIT" else f" at step {self.step}"))
        except _Closed:
            self._fail(self._exit_cause())
        if tag != b"INIT":
            self.used_s += time.monotonic() - t0
        if rtag == b"ERR_":
            text = body[:_MAX_TEXT].decode("utf-8", "replace")
            self._fail("".join(c if c.isprintable() else " " for c in text)[:1000])
        return rtag, body

    def _limit(self) -> tuple[float, str]:
        """(seconds the next call may take, the message of its limit)."""
        left = self.limits.episode_s - self.used_s
        per_episode = f"timeout: {self.limits.episode_s:g} s per episode exceeded"
        if left <= 0:
            self._fail(f"{per_episode} at step {self.step}")
        if self.limits.step_s <= left:
            return self.limits.step_s, f"timeout: {self.limits.step_s:g} s per step exceeded"
        return left, per_episode

    # ----------------------------------------------------------------------------------- policy
    def reset(self, mask=None) -> None:
        """Tell the controller that the episodes of the envs in ``mask`` (default all) start."""
        payload = b""
        if mask is not None:
            m = np.asarray(mask)
            payload = _pack_array(np.flatnonzero(m) if m.dtype == bool else m.ravel())
        limit, what = self._limit()
        rtag, _ = self._request(b"RSET", payload, limit, what)
        if rtag != b"OK__":
            self._fail(f"protocol_error: unexpected reply {rtag!r} to a reset")

    def __call__(self, obs) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        single = o.ndim == 1
        o = np.atleast_2d(o)
        want = (o.shape[0], self.slots)
        limit, what = self._limit()
        rtag, body = self._request(b"ACT_", _pack_array(o), limit, what, max_reply=4 + 16 + 8 * want[0] * want[1])
        if rtag != b"ACTN":
            self._fail(f"protocol_error: unexpected reply {rtag!r} at step {self.step}")
        try:
            act = _unpack_array(body, 2)
        except ValueError as err:
            self._fail(f"protocol_error: {err} at step {self.step}")
        if act.shape != want:
            self._fail(f"invalid_action: an action batch of shape {act.shape}; expected {want} at step {self.step}")
        bad = ~np.isfinite(act)
        if bad.any():
            kind = "NaN" if np.isnan(act[bad]).any() else "inf"
            self._fail(f"invalid_action: {kind} at step {self.step}")
        self.step += 1
        return act[0] if single else act

    def close(self) -> None:
        """Stop the child (QUIT, then SIGKILL to its process group) and remove its folder."""
        self._finalizer()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
