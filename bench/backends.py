"""Where the benchmark's jobs run: in this process, in a local process pool, or on Ray.

A backend takes a list of jobs and a picklable function ``fn(job) -> result`` and yields
``(job, result, error)`` as jobs finish (in completion order; ``error`` is the exception
text when ``fn`` raised, then ``result`` is None). The caller writes results as they come,
so nothing finished is lost when a run is interrupted. Results never depend on the
backend: a job's numbers are a function of the job alone.

* ``LocalBackend(workers=1)``: runs the jobs one after the other in this process.
* ``LocalBackend(workers=k > 1)``: a ``concurrent.futures.ProcessPoolExecutor`` of ``k``
  processes started with ``spawn`` (a clean interpreter: torch and numba are not forked
  mid-flight). Each worker limits torch to one thread (see ``worker_init``).
* ``RayBackend(address=None, num_cpus=None)``: ``ray.init(address=address)`` (a local
  Ray instance when ``address`` is None, with ``num_cpus`` CPUs), one Ray task per job
  (``num_cpus=1`` each). Ray is optional (``pip install 'quad_gym[ray]'``) and imported
  only here, only when this backend is built. Workers on a remote cluster must be able
  to import ``quad_gym``, ``baselines`` and ``train`` (install the package on every node,
  or pass a ``runtime_env`` through ``ray_init_kwargs``).
"""

from __future__ import annotations

import concurrent.futures.process as cfp
import os
import sys
import traceback
import ctypes
import multiprocessing as mp
import signal
import socket
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

__all__ = ["LocalBackend", "RayBackend", "make_backend", "worker_init", "exit_with_parent", "check_reachable"]


def worker_init() -> None:
    """Per-process setup: one BLAS/torch thread per worker (no oversubscription). torch is
    not imported here (the benchmark's workers normally never need it; when a policy falls
    back to its torch forward pass, ``load_policy(torch_threads=1)`` sets it)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class LocalBackend:
    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))

    def run(self, jobs, fn):
        jobs = list(jobs)
        if self.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                try:
                    yield job, fn(job), None
                except KeyboardInterrupt:
                    raise
                except Exception as e:  # reported, the run goes on
                    yield job, None, _error_text(e) + "\n" + traceback.format_exc(limit=4)
            return

        ctx = mp.get_context("spawn")
        n = min(self.workers, len(jobs))
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_pool_worker_init)
        pending = {pool.submit(fn, job): job for job in jobs}
        clean = False
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    job = pending.pop(fut)
                    try:
                        result = fut.result()
                    except Exception as e:
                        yield job, None, _error_text(e)
                    else:
                        yield job, result, None
            clean = True
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:  # interrupted, or the consumer stopped early: drop everything in flight, now
                procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown() forgets them
                try:
                    pool.shutdown(wait=False, cancel_futures=True)
                except OSError:  # its wake-up pipe closed under it (the pool broke meanwhile): stopping anyway
                    pass
                _terminate_workers(pool, procs)


def _terminate_workers(pool, procs) -> None:
    """Stop the pool's worker processes now (their running jobs are lost, never written)."""
    for proc in procs:
        try:
            proc.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass
    for proc in procs:
        proc.join(timeout=5)
    _forget_manager_thread(pool)


def _forget_manager_thread(pool) -> None:
    """Wait for the pool's manager thread to see its workers gone, and take it off the list that
    ``concurrent.futures`` wakes at exit: waking a pool whose pipe it already closed prints an
    ``OSError: [Errno 9]`` traceback after the one-line SIGTERM message."""

    thread = getattr(pool, "_executor_manager_thread", None)
    if thread is None:
        return
    thread.join(timeout=5)
    if not thread.is_alive():
        getattr(cfp, "_threads_wakeups", {}).pop(thread, None)


def _pool_worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent (which stops them), exit with their parent
    (:func:`exit_with_parent`), then :func:`worker_init`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent()
    worker_init()


def exit_with_parent(poll_s: float = 1.0) -> None:
    """Make this process end when its parent does, even if the parent is SIGKILLed (then no
    ``finally`` of the parent runs): on Linux the kernel sends SIGTERM (``prctl
    PR_SET_PDEATHSIG``); everywhere a daemon thread exits when the parent pid changes."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread below still works
            pass
    if os.getppid() != parent or parent == 1:  # the parent is already gone
        os._exit(1)

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """``RuntimeError`` naming ``address`` when nothing accepts a TCP connection there within
    ``timeout_s`` (``ray.init`` would wait forever). ``auto`` / ``local`` are not checked."""
    addr = address.split("://", 1)[-1]
    if address in ("auto", "local") or ":" not in addr:
        return
    host, _, port = addr.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise RuntimeError(f"--ray-address {address!r}: expected HOST:PORT, 'auto' or ray://HOST:PORT") from None
    try:
        with socket.create_connection((host.strip("[]"), port_n), timeout=timeout_s):
            pass
    except OSError as e:
        raise RuntimeError(f"cannot reach a Ray cluster at {address} within {timeout_s:g} s "
                           f"({e.strerror or type(e).__name__}); is it running? (ray status)") from None


class RayBackend:
    name = "ray"
    #: seconds to wait for a Ray cluster's address to accept a connection (checked before ``ray.init``)
    CONNECT_TIMEOUT_S = 10.0

    def __init__(self, address: str | None = None, num_cpus: int | None = None, **ray_init_kwargs):
        if address:
            check_reachable(address, self.CONNECT_TIMEOUT_S)
        try:
            import ray  # Ray (the ray extra): only for the Ray backend
        except ImportError as e:
            raise RuntimeError(
                "--backend ray needs Ray: pip install 'quad_gym[ray]' (or pip install ray)"
            ) from e
        self.ray = ray
        self._own = False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            kwargs.update(ray_init_kwargs)
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=num_cpus, **kwargs)
            self._own = True

    def run(self, jobs, fn):
        ray = self.ray

        @ray.remote(num_cpus=1)
        def _task(job):
            worker_init()
            return fn(job)

        pending = {}
        for job in jobs:
            pending[_task.remote(job)] = job
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    job = pending.pop(ref)
                    try:
                        yield job, ray.get(ref), None
                    except Exception as e:
                        yield job, None, _error_text(e)
        finally:
            for ref in pending:
                try:
                    ray.cancel(ref)
                except Exception:
                    pass

    def shutdown(self) -> None:
        if self._own and self.ray.is_initialized():
            self.ray.shutdown()
            self._own = False


def make_backend(name: str = "local", workers: int = 1, address: str | None = None):
    if name == "local":
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address=address, num_cpus=None if address else max(1, int(workers)))
    raise ValueError(f"unknown backend {name!r}; allowed: local, ray")
