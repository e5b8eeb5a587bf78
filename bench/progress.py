"""What ``quad-gym bench`` shows while its jobs fly: a live bar on a terminal, one line per job otherwise.

The bar counts episodes (jobs and the ETA in its text) and is redrawn every second by a
background thread, so the clock moves even while the first jobs wait for their workers
to load (or, on a fresh install, compile) the kernels; the text says so until the first
job is back. The ETA weighs the jobs left by :attr:`bench.jobs.Job.cost` (seconds flown x
envs), not by count (the longest jobs start first), at the rate since the first job was
back. Without a terminal each finished job is one plain line on the log (a file, CI), with
the same counts.
"""

from __future__ import annotations

import threading
import time

__all__ = ["JobProgress", "format_seconds"]


def format_seconds(s: float) -> str:
    s = max(0.0, float(s))
    return f"{s:.0f} s" if s < 90 else f"{int(s // 60)} min {int(s % 60):02d} s"


class JobProgress:
    """``update(job, ok)`` after each finished job; ``close()`` at the end (also when interrupted).

    ``bar``: a tqdm bar redrawn every ``refresh_s`` (needs tqdm; none without it). ``lines``:
    ``log`` one line per job. Both off: silent."""

    def __init__(self, jobs, bar: bool = False, lines: bool = False, log=print, refresh_s: float = 1.0):
        self.total_jobs = len(jobs)
        self.total_eps = sum(j.episode_count for j in jobs)
        self.total_cost = sum(j.cost for j in jobs) or 1.0
        self.jobs_done = self.eps_done = 0
        self.cost_done = self.cost_first = 0.0
        self.t0 = self.t_first = time.perf_counter()
        self.lines, self.log = lines, log
        self._bar = self._stop = self._thread = None
        self._lock = threading.Lock()
        if bar and self.total_jobs:
            try:
                from tqdm.auto import tqdm  # tqdm (optional): only for a live bar on a terminal
            except ImportError:
                return
            self._bar = tqdm(total=self.total_eps, desc="bench", unit="ep", dynamic_ncols=True, leave=True,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} episodes "
                                        "[{elapsed}{postfix}]")  # tqdm puts ", " before the postfix
            self._bar.set_postfix_str(self._text(), refresh=True)
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._tick, args=(refresh_s,), daemon=True)
            self._thread.start()

    def eta(self) -> float | None:
        """Seconds left at the rate since the first job came back (the wait for the first one is the
        workers loading, or compiling, the kernels: not the rate of the rest); until a second job
        is back, at the first one's rate. None before the first."""
        if not self.cost_done:
            return None
        left = self.total_cost - self.cost_done
        since = time.perf_counter() - self.t_first
        if self.cost_done > self.cost_first and since > 0:
            return since * left / (self.cost_done - self.cost_first)
        return (self.t_first - self.t0) * left / self.cost_done

    def _text(self) -> str:
        if not self.jobs_done:
            return (f"jobs 0/{self.total_jobs}; the first jobs load the kernels (a fresh install compiles them "
                    "once, minutes)")
        return f"jobs {self.jobs_done}/{self.total_jobs}; ETA {format_seconds(self.eta())}"

    def _tick(self, every: float) -> None:
        while not self._stop.wait(every):
            with self._lock:
                self._bar.set_postfix_str(self._text(), refresh=True)

    def update(self, job, ok: bool = True) -> None:
        with self._lock:
            self.jobs_done += 1
            self.eps_done += job.episode_count if ok else 0
            self.cost_done += job.cost
            if self.jobs_done == 1:
                self.t_first, self.cost_first = time.perf_counter(), self.cost_done
            if self._bar is not None:
                self._bar.update(job.episode_count)
                self._bar.set_postfix_str(self._text(), refresh=True)
        if self.lines:
            elapsed = time.perf_counter() - self.t0
            self.log(f"bench: job {self.jobs_done}/{self.total_jobs} {'done' if ok else 'FAILED'}: {job.scenario} / "
                     f"{job.label}, {job.episode_count} episodes; {self.eps_done}/{self.total_eps} episodes, "
                     f"{format_seconds(elapsed)} elapsed, ETA {format_seconds(self.eta() or 0.0)}")

    def close(self) -> None:
        if self._stop is not None:
            self._stop.set()
            self._thread.join()
        if self._bar is not None:
            self._bar.close()
