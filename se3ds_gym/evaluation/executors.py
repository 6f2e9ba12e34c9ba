"""Where the units run: in this process, in a local process pool, or on a Ray cluster.

An executor runs ``fn(*args)`` for every job and yields ``(index, result)`` as each finishes,
in completion order. It schedules nothing itself: the standard library's
:class:`concurrent.futures.ProcessPoolExecutor` or Ray do. Arguments wrapped in
:class:`Shared` are the same object for many jobs (a task's demos); Ray stores them once in
its object store, the other executors pass them along.

Why the local pool is a process pool and not a local Ray instance: it starts in well under a
second with no daemon (a local Ray instance starts a GCS server and a raylet in seconds, and
keeps them resident), and on one machine it gives the same results (``tests/test_eval_units``
checks both). Workers are started with ``spawn``: forking a process that holds torch's and
OpenMP's threads can deadlock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Protocol

from se3ds_gym.evaluation.errors import EvaluationError

__all__ = ["Executor", "PoolExecutor", "RayExecutor", "SerialExecutor", "Shared", "make_executor"]


class Shared:
    """An argument passed to many jobs (stored once in Ray's object store)."""

    __slots__ = ("value",)

    def __init__(self, value) -> None:
        self.value = value


def _plain(args: Sequence) -> tuple:
    return tuple(a.value if isinstance(a, Shared) else a for a in args)


class Executor(Protocol):
    """Runs jobs and yields ``(index, result)`` as each finishes.

    A job whose worker died (rather than ``fn`` returning) yields the exception as its result.
    """

    name: str

    def run(
        self, fn: Callable, jobs: Sequence[Sequence], *, on_change: Callable[[], None] | None
    ) -> Iterator[tuple[int, object]]:
        """``fn(*jobs[i])`` for every ``i``, yielded as ``(i, result)`` in completion order.

        ``on_change`` is called when the running jobs may have changed (about once a second
        at most while nothing finishes), for a progress display.
        """
        ...

    def running(self) -> list[int]:
        """Indices of the jobs started and not finished (best effort, for progress)."""
        ...


class SerialExecutor:
    """One job after another, in this process."""

    name = "serial"

    def __init__(self) -> None:
        self._current: list[int] = []

    def run(self, fn, jobs, *, on_change=None):
        for i, args in enumerate(jobs):
            self._current = [i]
            if on_change is not None:
                on_change()
            result = fn(*_plain(args))
            self._current = []
            yield i, result

    def running(self) -> list[int]:
        return list(self._current)


class PoolExecutor:
    """``workers`` processes on this machine (:class:`concurrent.futures.ProcessPoolExecutor`).

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1).
    """

    name = "pool"

    def __init__(self, workers: int) -> None:
        if not (isinstance(workers, int) and workers >= 1):
            raise EvaluationError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self._futures: dict = {}

    def run(self, fn, jobs, *, on_change=None):
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, max(1, len(jobs))),
            mp_context=multiprocessing.get_context("spawn"),
        )
        pending: set = set()
        try:
            self._futures = {pool.submit(fn, *_plain(a)): i for i, a in enumerate(jobs)}
            pending = set(self._futures)
            while pending:
                done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                if on_change is not None:
                    on_change()
                for f in sorted(done, key=self._futures.__getitem__):
                    exc = f.exception()
                    if isinstance(exc, KeyboardInterrupt):
                        raise exc
                    # A worker that died (BrokenProcessPool) fails its jobs, not the run.
                    yield self._futures[f], (f.result() if exc is None else exc)
        finally:
            # On an interrupt or an error: drop the queued jobs, do not wait for running ones.
            pool.shutdown(wait=not pending, cancel_futures=True)
            self._futures = {}

    def running(self) -> list[int]:
        # The pool marks a job running when it queues it for a worker (one ahead): the
        # ``workers`` oldest of those are the ones executing.
        return sorted(i for f, i in self._futures.items() if f.running())[: self.workers]


class RayExecutor:
    """Jobs as Ray tasks, on an existing cluster or on a local instance started here.

    Parameters
    ----------
    address : str or None
        Passed to ``ray.init``: ``"auto"`` (the cluster this machine belongs to),
        ``"ray://host:10001"`` (Ray client), ``"host:6379"``, or ``"local"`` (start a local
        instance with ``num_cpus``). When Ray is already initialised in this process that
        instance is used and ``address`` is ignored.
    num_cpus : int or None
        CPUs of a local instance (``address="local"``); None lets Ray count them.
    cpus_per_job : int
        Ray CPU resources each job asks for (its thread count).
    """

    name = "ray"

    def __init__(self, address: str | None, *, num_cpus: int | None = None, cpus_per_job=1):
        self.address = address
        self.num_cpus = num_cpus
        self.cpus_per_job = cpus_per_job
        self._refs: dict = {}
        self._slots = 1

    def _init(self) -> bool:
        """Connect (or start); True if this executor owns the Ray instance."""
        import logging

        import ray

        if ray.is_initialized():
            return False
        kwargs = {"include_dashboard": False, "logging_level": logging.WARNING}
        if self.address in (None, "local"):
            kwargs["num_cpus"] = self.num_cpus
        try:
            ray.init(address=self.address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise EvaluationError(f"cannot connect to Ray at {self.address!r}: {exc}") from None
        return True

    def run(self, fn, jobs, *, on_change=None):
        import ray

        owned = self._init()
        self._slots = max(1, int(ray.cluster_resources().get("CPU", 1) // self.cpus_per_job))
        try:
            remote = ray.remote(fn).options(num_cpus=self.cpus_per_job)
            stored: dict[int, object] = {}

            def ref(a):
                if not isinstance(a, Shared):
                    return a
                if id(a) not in stored:
                    stored[id(a)] = (a, ray.put(a.value))  # keep ``a`` alive: ids stay unique
                return stored[id(a)][1]

            self._refs = {remote.remote(*map(ref, args)): i for i, args in enumerate(jobs)}
            i_of = dict(self._refs)
            pending = list(self._refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                if on_change is not None:
                    on_change()
                for r in done:
                    try:
                        out = ray.get(r)
                    except ray.exceptions.RayError as exc:
                        # The task's worker died (after Ray's own retries): the job fails.
                        out = exc
                    del self._refs[r]
                    yield i_of[r], out
        finally:
            for r in self._refs:
                ray.cancel(r)
            self._refs = {}
            if owned:
                ray.shutdown()

    def running(self) -> list[int]:
        # Ray does not say cheaply which tasks have started; it starts them roughly in
        # submission order, as many as the cluster has CPUs for.
        return sorted(self._refs.values())[: self._slots]


def make_executor(
    workers: int = 1, ray_address: str | None = None, *, threads_per_job: int = 1
) -> Executor:
    """The executor for ``--workers`` and ``--ray-address``.

    ``ray_address`` given: a :class:`RayExecutor` (``workers`` is the CPU count of a
    ``"local"`` instance); otherwise serial for one worker, a :class:`PoolExecutor` for more.
    """
    if not (isinstance(workers, int) and workers >= 1):
        raise EvaluationError(f"--workers must be an integer >= 1, got {workers!r}")
    if ray_address is not None:
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise EvaluationError(f"--ray-address needs Ray ({exc})") from None
        local_cpus = workers * threads_per_job if workers > 1 else None
        return RayExecutor(ray_address, num_cpus=local_cpus, cpus_per_job=threads_per_job)
    return SerialExecutor() if workers == 1 else PoolExecutor(workers)
