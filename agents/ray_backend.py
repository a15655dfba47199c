"""Ray as the scale-out engine: map a top-level function over argument tuples as Ray tasks.

    results = map_jobs(run_one, [(a1, b1), (a2, b2)])              # a local Ray on this machine
    results = map_jobs(run_one, jobs, address="10.0.0.5:6379")    # an existing cluster

:func:`map_jobs` is what the leaderboard (``backend="ray"``) and the study (:mod:`agents.study`)
call. Each tuple becomes one task ``fn(*args)`` with one CPU; the results come back in the input
order and are exactly what ``[fn(*a) for a in args]`` returns here, since the functions mapped
are deterministic in their arguments (every random draw is seeded by them) and Ray only moves
them: the function and its arguments are pickled (cloudpickle) into Ray's object store, run in a
worker process, and the return value is pickled back.

Ray is started here only when this process is not connected yet: ``ray.init(num_cpus=...)``
(default ``os.cpu_count()``, no dashboard) for a local instance, ``ray.init(address=...)`` to
join an existing cluster (``ray start --head`` / the cluster launcher; docs/studies.md), and it
is shut down again at the end. A process that already called ``ray.init`` keeps its session.

Errors: a task that raises re-raises its own exception here (a :class:`GsomError` keeps its
message, so the CLI still prints one line); a missing Ray is a :class:`GsomError` with the
install command.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from types import ModuleType

from gsom_env.errors import GsomError

__all__ = ["map_jobs", "ray_session", "require_ray"]


def require_ray() -> ModuleType:
    """The ``ray`` module, or a clear error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise GsomError(
            'the ray backend needs Ray: pip install -e ".[ray]" (Ray with its Tune and RLlib parts, '
            "see docs/studies.md)"
        ) from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[ModuleType]:
    """Connected to Ray inside the block: an existing session is reused; otherwise Ray is started
    locally with ``num_cpus`` (default: this machine's), or joins the cluster at ``address``, and
    is shut down on leaving."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs = {"include_dashboard": False, "logging_level": "WARNING", "log_to_driver": False}
    if address:
        ray.init(address=address, **kwargs)
    else:
        from gsom_env.validate import integer

        n = integer(num_cpus if num_cpus is not None else (os.cpu_count() or 1), "num_cpus", lo=1, hi=100_000)
        ray.init(num_cpus=n, **kwargs)
    try:
        yield ray
    finally:
        ray.shutdown()


def _cause(err: BaseException) -> BaseException:
    cause = getattr(err, "cause", None)
    return cause if isinstance(cause, BaseException) else err


def map_jobs(
    fn: Callable,
    args: Iterable[Sequence],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    on_result: Callable[[int, object], None] | None = None,
) -> list:
    """``[fn(*a) for a in args]`` as Ray tasks (one CPU each), results in input order.

    ``fn`` must be a top-level (importable) function; ``on_result(i, result)`` is called as each
    task finishes (in completion order), e.g. to advance a progress bar."""
    jobs = [tuple(a) for a in args]
    if not jobs:
        return []
    with ray_session(address, num_cpus) as ray:
        remote = ray.remote(num_cpus=1)(fn)
        refs = [remote.remote(*a) for a in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list = [None] * len(refs)
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    i = index[ref]
                    results[i] = ray.get(ref)
                    if on_result is not None:
                        on_result(i, results[i])
        except ray.exceptions.RayTaskError as err:
            for ref in pending:
                ray.cancel(ref)
            raise _cause(err) from None
    return results
