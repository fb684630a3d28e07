"""One interface for running many tasks: local worker processes or a Dask cluster.

``make_executor(workers=N)`` starts N local worker processes; ``make_executor(scheduler=
'tcp://host:port')`` connects to a Dask scheduler (``distributed``). Either runs
``function(task)`` for every task, with ``function`` a module-level function (it is sent
by name) and ``task`` a plain description that pickles by value, and reports each task
once: done (its value) or lost (why). Callers never see which kind of executor they have.

Local workers are ``spawn``-ed processes with one BLAS thread each (``OMP_NUM_THREADS``,
``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` = 1) that get one task at a time. A worker
that dies (killed, out of memory) loses only the task it had: that task is reported lost
with the worker's pid and exit code, the other workers go on with the rest. Dask's own
worker processes get one BLAS thread from Dask (its ``distributed.nanny.pre-spawn-environ``
default); start them with ``--nthreads 1``. Dask re-runs the tasks of a worker that dies on
the others; a task it gives up on (``KilledWorker``) is reported lost.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

import abc
import multiprocessing
import multiprocessing.connection
import os
import signal
import uuid
from collections import deque
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from urllib.parse import urlsplit

#: Environment of a local worker process: one BLAS/OpenMP thread.
ONE_THREAD_ENV = {'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1',
                  'MKL_NUM_THREADS': '1'}
#: How long to wait for a Dask scheduler to answer (s).
CONNECT_TIMEOUT_S = 5.0
#: Schemes of a Dask scheduler address.
SCHEMES = ('tcp', 'tls')

OnDone = Callable[[int, object], None]
OnLost = Callable[[int, str], None]
OnAssign = Callable[[int, int], None]


class Executor(abc.ABC):
    """Runs ``function(task)`` for tasks ``(task_id, task)`` and reports each one once."""

    #: What runs the tasks, for messages ("2 local worker processes").
    description: str = ''

    @abc.abstractmethod
    def run(self, function: Callable, tasks: Iterable[tuple[int, object]], on_done: OnDone,
            on_lost: OnLost, on_assign: OnAssign | None = None) -> None:
        """Run every task; call ``on_done(task_id, value)`` or ``on_lost(task_id, reason)``.

        ``on_assign(task_id, worker_pid)`` is called when a local worker takes a task (not
        for Dask, whose scheduler decides). Returns when every task is reported.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Stop what this executor started (local workers by pid; the Dask client)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- local worker processes --------------------------------------------------------------

def _worker_main(conn) -> None:
    """A local worker: run the tasks it is sent until told to stop."""
    # Ctrl-C is the parent's to handle: it stops the workers by pid.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        task_id, function, task = message
        try:
            reply = (task_id, True, function(task))
        except Exception as exc:  # noqa: BLE001 - reported as the task's loss, by name
            reply = (task_id, False, f'{type(exc).__name__}: {exc}')
        conn.send(reply)


@contextmanager
def _environment(values: dict):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


class _Worker:
    def __init__(self, context, index: int):
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child,),
                                       name=f'rwbike-worker-{index}', daemon=True)
        self.process.start()
        child.close()
        self.task_id: int | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    def death(self) -> str:
        self.process.join(timeout=1.0)
        code = self.process.exitcode
        how = f'signal {-code}' if code is not None and code < 0 else f'exit code {code}'
        return f'worker pid {self.pid} died ({how})'


class LocalExecutor(Executor):
    """``workers`` local processes (``spawn``), one task each at a time.

    Raises
    ------
    ValueError
        If ``workers`` is not an integer >= 1.
    """

    def __init__(self, workers: int):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f'workers must be an integer >= 1, got {workers!r}')
        self.workers = workers
        self.description = f'{workers} local worker process{"es" if workers > 1 else ""}'
        context = multiprocessing.get_context('spawn')
        with _environment(ONE_THREAD_ENV):
            self._pool = [_Worker(context, i) for i in range(workers)]

    @property
    def pids(self) -> list[int]:
        """The pids of the workers still alive."""
        return [w.pid for w in self._pool if w.process.is_alive()]

    def run(self, function, tasks, on_done, on_lost, on_assign=None) -> None:
        pending = deque(tasks)
        idle = [w for w in self._pool if w.process.is_alive()]
        busy: list[_Worker] = []
        reports: list[tuple] = []   # (callback, task_id, value), called after dispatching
        while pending or busy:
            # Hand out work first, report after: a worker never waits for the callbacks.
            while pending and idle:
                worker = idle.pop(0)
                task_id, task = pending.popleft()
                try:
                    worker.conn.send((task_id, function, task))
                except (BrokenPipeError, OSError):
                    pending.appendleft((task_id, task))
                    self._pool.remove(worker)
                    continue
                worker.task_id = task_id
                busy.append(worker)
                if on_assign is not None:
                    reports.append((on_assign, task_id, worker.pid))
            for callback, task_id, value in reports:
                callback(task_id, value)
            reports = []
            if not busy:
                for task_id, _ in pending:
                    on_lost(task_id, 'no worker left (every worker process died)')
                return
            waitables = [w.conn for w in busy] + [w.process.sentinel for w in busy]
            ready = set(multiprocessing.connection.wait(waitables))
            for worker in list(busy):
                died = worker.process.sentinel in ready
                if worker.conn in ready or (died and worker.conn.poll()):
                    try:
                        task_id, ok, value = worker.conn.recv()
                    except (EOFError, OSError):
                        ok = None
                    if ok is not None:
                        busy.remove(worker)
                        worker.task_id = None
                        reports.append((on_done if ok else on_lost, task_id, value))
                        if worker.process.is_alive():
                            idle.append(worker)
                        else:
                            self._pool.remove(worker)
                        continue
                if died or not worker.process.is_alive():
                    busy.remove(worker)
                    self._pool.remove(worker)
                    reports.append((on_lost, worker.task_id, worker.death()))
        for callback, task_id, value in reports:
            callback(task_id, value)

    def close(self) -> None:
        for worker in self._pool:
            try:
                worker.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for worker in self._pool:
            worker.process.join(timeout=5.0)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join(timeout=5.0)
            worker.conn.close()
        self._pool = []


# --- Dask --------------------------------------------------------------------------------

def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it reads ``tcp://host:port`` (or ``tls://``), else ValueError."""
    parts = urlsplit(str(address))
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in SCHEMES or not parts.hostname or port is None or parts.path:
        raise ValueError(f'--scheduler must be a Dask scheduler address like '
                         f'tcp://127.0.0.1:8786, got {address!r}')
    return str(address)


class DaskExecutor(Executor):
    """Tasks on a Dask cluster through its scheduler at ``address``.

    Raises
    ------
    ValueError
        If the address is malformed, the scheduler cannot be reached within
        ``timeout_s``, or it has no workers.
    """

    def __init__(self, address: str, timeout_s: float = CONNECT_TIMEOUT_S):
        # distributed takes a second to import: only when a cluster is asked for.
        from distributed import Client

        self.address = check_scheduler_address(address)
        try:
            self.client = Client(self.address, timeout=f'{timeout_s}s', set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f'cannot reach the Dask scheduler at {self.address} '
                             f'({type(exc).__name__}: {exc})') from None
        workers = self.client.scheduler_info().get('workers', {})
        if not workers:
            self.client.close()
            raise ValueError(f'the Dask scheduler at {self.address} has no workers')
        threads = sum(int(w.get('nthreads', 1)) for w in workers.values())
        self.workers = len(workers)
        self.description = (f'the Dask cluster at {self.address} ({len(workers)} workers, '
                            f'{threads} threads)')

    def run(self, function, tasks, on_done, on_lost, on_assign=None) -> None:
        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        futures = {}
        for task_id, task in tasks:
            future = self.client.submit(function, task, key=f'rwbike-{token}-{task_id}',
                                        pure=False)
            futures[future] = task_id
        for future in as_completed(list(futures), loop=self.client.loop):
            task_id = futures.pop(future)
            if future.status == 'finished':
                on_done(task_id, future.result())
            else:
                exc = future.exception()
                on_lost(task_id, f'{type(exc).__name__}: {exc}')
            future.release()

    def close(self) -> None:
        self.client.close()


def make_executor(workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor for the command line's ``--workers N`` or ``--scheduler ADDRESS``.

    Parameters
    ----------
    workers : int, optional
        Local worker processes; default the number of CPUs.
    scheduler : str, optional
        A Dask scheduler address (then ``workers`` must not be given).
    """
    if scheduler is not None:
        if workers is not None:
            raise ValueError('give either --workers (local processes) or --scheduler (a Dask '
                             'cluster), not both')
        return DaskExecutor(scheduler)
    return LocalExecutor(workers if workers is not None else (os.cpu_count() or 1))
