"""A local process pool in which a dying worker loses only the task it was running.

`concurrent.futures.ProcessPoolExecutor` cannot say which task killed a worker: when one
worker process dies (a segfault, the out-of-memory killer, `kill -9`), it marks the whole pool
broken and fails every pending task. `WorkerPool` hands each worker one task at a time over
its own pipe, so it knows what every worker is running: when a worker dies, that task's
future gets `WorkerDied` (exit code or signal) and a new worker takes its place; the other
tasks go on. It is a `concurrent.futures.Executor`, so `sweep` and `design_sweep` take it as
they take a Dask `Client.get_executor()`.

Workers are started with the "spawn" method (a fresh interpreter: no threads or locks copied
from the parent, the same on every platform) and the environment of `env` (by default one
BLAS/OpenMP thread per worker, as Dask's nanny sets it: the workers are the parallelism).
Each runs `initializer(*initargs)` once before its first task (e.g. warming the table caches)
and ignores SIGINT: the parent decides what an interrupt does (`terminate()`).
"""

from __future__ import annotations

import collections
import itertools
import multiprocessing
import os
import signal
import threading
import traceback
from concurrent.futures import Executor, Future
from multiprocessing.connection import wait

__all__ = ["WorkerPool", "WorkerDied", "PoolBroken", "WORKER_ENV"]

WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_START_LOCK = threading.Lock()        # os.environ is changed around Process.start()


class WorkerDied(RuntimeError):
    """The worker process running a task exited before returning its result."""


class PoolBroken(RuntimeError):
    """The pool cannot run tasks (a worker's initializer failed): not the fault of a task."""


class _RemoteError(RuntimeError):
    """An exception of a task that could not be pickled back, as text."""


def _worker_main(conn, initializer, initargs):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        try:
            initializer(*initargs)
        except BaseException:                       # noqa: B036 - reported to the parent
            conn.send(("init-failed", traceback.format_exc()))
            return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):                 # the parent is gone
            return
        if msg is None:
            return
        task_id, fn, args, kwargs = msg
        try:
            reply = (task_id, True, fn(*args, **kwargs))
        except BaseException as exc:                # noqa: B036 - returned to the caller
            reply = (task_id, False, exc)
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return
        except Exception as exc:                    # noqa: BLE001 - an unpicklable result
            text = f"{type(reply[2]).__name__}: {reply[2]}" if not reply[1] else \
                f"the result could not be sent back ({type(exc).__name__}: {exc})"
            try:
                conn.send((task_id, False, _RemoteError(text)))
            except (EOFError, OSError):
                return


class _Worker:
    __slots__ = ("process", "conn", "task", "ready")

    def __init__(self, process, conn):
        self.process, self.conn, self.task, self.ready = process, conn, None, False


def _exit_text(code) -> str:
    if code is None:
        return "exit code unknown"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class WorkerPool(Executor):
    """`max_workers` worker processes; see the module docstring."""

    def __init__(self, max_workers: int = 2, initializer=None, initargs=(), env=None,
                 context: str = "spawn"):
        max_workers = int(max_workers)
        if max_workers < 1:
            raise ValueError(f"max_workers must be >= 1, got {max_workers}")
        self._ctx = multiprocessing.get_context(context)
        self._initializer, self._initargs = initializer, tuple(initargs)
        self._env = dict(WORKER_ENV if env is None else env)
        self._tasks: collections.deque = collections.deque()
        self._ids = itertools.count()
        self._lock = threading.RLock()
        self._wake_r, self._wake_w = self._ctx.Pipe(duplex=False)
        self._workers: list[_Worker] = []
        self._shutdown = False
        self._terminating = False
        self._wake_pending = False
        self._broken = None
        self.started = 0                    # worker processes started, replacements included
        self.deaths = 0                     # workers that died while running a task
        for _ in range(max_workers):
            self._start_worker()
        self._thread = threading.Thread(target=self._manage, name="WorkerPool", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ Executor API
    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut = Future()
        with self._lock:
            if self._shutdown:
                raise RuntimeError("cannot schedule new futures after shutdown")
            if self._broken:
                raise PoolBroken(self._broken)
            self._tasks.append((next(self._ids), fut, fn, args, kwargs))
            self._wake()
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._shutdown = True
            if cancel_futures:
                while self._tasks:
                    self._tasks.popleft()[1].cancel()
            self._wake()
        if wait:
            self._thread.join()

    def terminate(self) -> None:
        """Stop now: cancel what has not started, kill the workers (their tasks fail with
        WorkerDied) and wait for them."""
        with self._lock:
            self._shutdown = self._terminating = True
            while self._tasks:
                self._tasks.popleft()[1].cancel()
            workers = list(self._workers)
        for w in workers:
            if w.process.is_alive():
                w.process.kill()
        with self._lock:
            self._wake()
        self._thread.join()

    @property
    def pids(self) -> list:
        return [w.process.pid for w in self._workers]

    # ------------------------------------------------------------------ internals
    def _wake(self):
        """Wake the manager thread (the lock is held); one pending byte is enough, so the
        pipe never fills however many tasks are submitted."""
        if not self._wake_pending:
            self._wake_pending = True
            try:
                self._wake_w.send_bytes(b"")
            except OSError:
                pass

    def _start_worker(self):
        parent, child = self._ctx.Pipe(duplex=True)
        process = self._ctx.Process(target=_worker_main, name="conefmu-worker", daemon=True,
                                    args=(child, self._initializer, self._initargs))
        with _START_LOCK:
            saved = {k: os.environ.get(k) for k in self._env}
            os.environ.update(self._env)
            try:
                process.start()
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        child.close()
        self._workers.append(_Worker(process, parent))
        self.started += 1

    def _dispatch(self):
        """Give a task to every idle, ready worker (the lock is held)."""
        for w in self._workers:
            if not self._tasks:
                return
            if w.task is not None or not w.ready:
                continue
            while self._tasks:
                task_id, fut, fn, args, kwargs = self._tasks[0]
                if fut.cancelled():
                    self._tasks.popleft()
                    continue
                try:
                    w.conn.send((task_id, fn, args, kwargs))
                except (EOFError, OSError):
                    break               # w died between tasks: the task stays queued
                except Exception as exc:          # noqa: BLE001 - e.g. unpicklable args
                    self._tasks.popleft()
                    if fut.set_running_or_notify_cancel():
                        fut.set_exception(exc)
                    continue
                self._tasks.popleft()
                # a future cancelled meanwhile: the worker's result is dropped
                w.task = (task_id, fut if fut.set_running_or_notify_cancel() else None)
                break

    def _fail_all(self, message: str):
        self._broken = message
        while self._tasks:
            fut = self._tasks.popleft()[1]
            if fut.set_running_or_notify_cancel():
                fut.set_exception(PoolBroken(message))

    def _receive(self, w: _Worker) -> bool:
        """Read one message of worker w; False if its pipe is closed."""
        try:
            msg = w.conn.recv()
        except (EOFError, OSError):
            return False
        if msg[0] == "ready":
            w.ready = True
        elif msg[0] == "init-failed":
            self._fail_all(f"a worker's initializer failed:\n{msg[1]}")
        else:
            task_id, ok, value = msg
            if w.task is not None and w.task[0] == task_id:
                fut = w.task[1]
                w.task = None
                if fut is None:
                    pass
                elif ok:
                    fut.set_result(value)
                else:
                    fut.set_exception(value)
        return True

    def _bury(self, w: _Worker):
        """Worker w has exited: fail its task, replace it unless shutting down."""
        w.process.join()
        self._workers.remove(w)
        w.conn.close()
        if w.task is not None:
            self.deaths += 1
            if w.task[1] is not None:
                w.task[1].set_exception(WorkerDied(
                    f"worker process {w.process.pid} died while running this task "
                    f"({_exit_text(w.process.exitcode)})"))
        if not self._terminating and not self._broken:
            self._start_worker()

    def _manage(self):
        while True:
            with self._lock:
                self._dispatch()
                idle = all(w.task is None for w in self._workers)
                if idle and (self._broken or (self._shutdown and not self._tasks)):
                    break
                conns = {w.conn: w for w in self._workers}
                sentinels = {w.process.sentinel: w for w in self._workers}
            ready = wait(list(conns) + list(sentinels) + [self._wake_r])
            with self._lock:
                if self._wake_r in ready:
                    while self._wake_r.poll():
                        self._wake_r.recv_bytes()
                    self._wake_pending = False
                dead = []
                for obj in ready:
                    if obj in conns:
                        w = conns[obj]
                        while True:
                            if not self._receive(w):
                                dead.append(w)
                                break
                            if not w.conn.poll():
                                break
                    elif obj in sentinels:
                        dead.append(sentinels[obj])
                for w in dict.fromkeys(dead):
                    if w in self._workers:
                        while not w.conn.closed and w.conn.poll():   # a result sent before
                            if not self._receive(w):                  # the exit counts
                                break
                        if w.process.is_alive() and not w.conn.closed:
                            w.process.kill()
                        self._bury(w)
        # shut down: tell the workers to stop and wait for them
        for w in list(self._workers):
            try:
                w.conn.send(None)
            except (EOFError, OSError):
                pass
        for w in list(self._workers):
            w.process.join(timeout=5)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            if w.task is not None and w.task[1] is not None and not w.task[1].done():
                w.task[1].set_exception(WorkerDied(
                    f"worker process {w.process.pid} was stopped while running this task"))
            w.conn.close()
        self._workers.clear()
        self._wake_r.close()
        self._wake_w.close()
