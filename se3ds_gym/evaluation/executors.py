"""Where the units run: in this process, in a local process pool, or on a Ray cluster.

An executor runs ``fn(*args)`` for every job and yields ``(index, result)`` as each finishes,
in completion order. Arguments wrapped in :class:`Shared` are the same object for many jobs
(a task's demos); Ray stores them once in its object store, the other executors pass them
along.

The local pool hands each job to an idle worker process itself (in submission order), so it
knows which job each worker runs: a worker that dies (killed, out of memory) fails that job
only, and a new worker takes the rest. However the run ends (done, an error, Ctrl-C, SIGTERM),
its workers are stopped and reaped before :meth:`PoolExecutor.run` returns, and a worker whose
driver dies (SIGKILL) exits by itself. Why a process pool and not a local Ray instance: it
starts in well under a second with no daemon (a local Ray instance starts a GCS server and a
raylet in seconds, and keeps them resident), and on one machine it gives the same results
(``tests/test_eval_units`` checks both). Workers are started with ``spawn``: forking a process
that holds torch's and OpenMP's threads can deadlock.

A local Ray instance started here binds to the loopback address (127.0.0.1) with no dashboard:
nothing it serves is reachable from the network.
"""

from __future__ import annotations

import os
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Protocol

from se3ds_gym.evaluation.errors import EvaluationError

__all__ = [
    "Executor",
    "PoolExecutor",
    "RayExecutor",
    "SerialExecutor",
    "Shared",
    "WorkerDiedError",
    "make_executor",
]

#: The address a local Ray instance started by this package binds to.
RAY_LOCAL_ADDRESS = "127.0.0.1"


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


class WorkerDiedError(RuntimeError):
    """The worker process that ran a job ended before it returned (the job's result)."""


def _exit_when_parent_dies() -> None:
    import multiprocessing.connection

    parent = multiprocessing.parent_process()
    if parent is not None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)


def _worker_main(conn) -> None:
    """A pool worker: runs the jobs it receives until told to stop (None) or its driver ends."""
    threading.Thread(target=_exit_when_parent_dies, daemon=True).start()
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if job is None:
            return
        fn, args = job
        try:
            msg = ("ok", fn(*args))
        except KeyboardInterrupt as exc:
            msg = ("interrupted", str(exc))
        except BaseException as exc:  # reported to the driver as the result
            msg = ("error", exc)
        try:
            conn.send(msg)
        except KeyboardInterrupt:
            return
        except Exception as exc:  # an unpicklable result
            conn.send(("error", RuntimeError(f"the result could not be sent back: {exc!r}")))
        if msg[0] == "interrupted":
            return


class _Worker:
    """One worker process and the driver's end of its pipe."""

    def __init__(self, ctx) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child,), daemon=True)
        self.process.start()
        child.close()
        self.job: int | None = None

    def death(self) -> tuple[str, bool]:
        """How the worker ended, and whether by a signal that stops the whole run (SIGINT,
        SIGTERM, SIGHUP: sent to the process group, by a terminal or ``kill``)."""
        self.process.join(timeout=5)
        code = self.process.exitcode
        if code is not None and code < 0:
            try:
                sig = signal.Signals(-code)
            except ValueError:
                return f"killed by signal {-code}", False
            return f"killed by {sig.name}", sig.name in ("SIGINT", "SIGTERM", "SIGHUP")
        return f"exit status {code}", False

    def stop(self, *, kill: bool) -> None:
        if self.process.is_alive():
            if kill:
                self.process.terminate()
            else:
                try:
                    self.conn.send(None)
                except OSError:
                    self.process.terminate()
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class PoolExecutor:
    """``workers`` processes on this machine, each running one job at a time.

    A worker that dies during a job fails that job (its result is a :class:`WorkerDiedError`)
    and is replaced; the other jobs run as if nothing happened.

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
        self._busy: list[_Worker] = []

    def run(self, fn, jobs, *, on_change=None):
        import multiprocessing
        from multiprocessing.connection import wait

        ctx = multiprocessing.get_context("spawn")
        queue = deque(range(len(jobs)))
        n = min(self.workers, max(1, len(jobs)))
        workers: list[_Worker] = []
        ok = False
        try:
            while queue or self._busy:
                while queue and len(self._busy) < n:
                    idle = [w for w in workers if w.job is None]
                    w = idle[0] if idle else _Worker(ctx)
                    if not idle:
                        workers.append(w)
                    i = queue.popleft()
                    try:
                        w.conn.send((fn, _plain(jobs[i])))
                    except (BrokenPipeError, ConnectionResetError):
                        # died before it took the job: the job runs on another worker
                        queue.appendleft(i)
                        workers.remove(w)
                        w.stop(kill=True)
                        continue
                    w.job = i
                    self._busy.append(w)
                if on_change is not None:
                    on_change()
                ready = set(
                    wait(
                        [w.conn for w in self._busy] + [w.process.sentinel for w in self._busy],
                        timeout=1.0,
                    )
                )
                finished = []
                for w in list(self._busy):
                    if w.conn in ready or w.process.sentinel in ready:
                        try:
                            kind, payload = w.conn.recv() if w.conn.poll() else (None, None)
                        except (EOFError, OSError):
                            kind, payload = None, None
                        if kind is None:
                            how, stops_run = w.death()
                            workers.remove(w)
                            w.conn.close()
                            if stops_run:
                                raise KeyboardInterrupt(f"a worker process was {how}")
                            payload = WorkerDiedError(
                                f"the worker process running this unit died ({how})"
                            )
                        elif kind == "interrupted":
                            raise KeyboardInterrupt(payload)
                        finished.append((w.job, payload))
                        self._busy.remove(w)
                        w.job = None
                for i, out in sorted(finished, key=lambda x: x[0]):
                    yield i, out
            ok = True
        finally:
            # Done: each worker is told to stop; otherwise (an error, Ctrl-C, SIGTERM, the
            # caller stopped iterating) they are terminated. Either way they are reaped.
            for w in workers:
                w.stop(kill=not ok)
            self._busy = []

    def running(self) -> list[int]:
        return sorted(w.job for w in self._busy if w.job is not None)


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
    max_retries : int or None
        How often Ray reruns a job whose worker died (None: Ray's default); then the job fails
        with the error Ray gives, and the other jobs go on.

    A local instance (``address`` None or ``"local"``) binds to 127.0.0.1, without dashboard.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None,
        *,
        num_cpus: int | None = None,
        cpus_per_job=1,
        max_retries: int | None = None,
    ):
        self.address = address
        self.num_cpus = num_cpus
        self.cpus_per_job = cpus_per_job
        self.max_retries = max_retries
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
            kwargs["_node_ip_address"] = RAY_LOCAL_ADDRESS
        handlers = _python_handlers()
        try:
            ray.init(address=self.address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise EvaluationError(f"cannot connect to Ray at {self.address!r}: {exc}") from None
        finally:
            # Ray's core worker installs its own C-level handlers (SIGTERM: log and abort);
            # the Python ones in place (se3ds-eval's: stop the run like Ctrl-C) win again.
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        return True

    def run(self, fn, jobs, *, on_change=None):
        import ray

        owned = self._init()
        self._slots = max(1, int(ray.cluster_resources().get("CPU", 1) // self.cpus_per_job))
        try:
            options = {"num_cpus": self.cpus_per_job}
            if self.max_retries is not None:
                options["max_retries"] = self.max_retries
            remote = ray.remote(fn).options(**options)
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


def _python_handlers() -> dict:
    """The Python-level handlers of SIGINT, SIGTERM and SIGHUP (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    out = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None and callable(signal.getsignal(sig)):
            out[sig] = signal.getsignal(sig)
    return out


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
