"""Running a sweep: the job function, a local process pool and Ray, both writing to one results store.

Both backends call the same job function (:func:`run_job`: load the scenario, one closed-loop run in one libsumo
simulation) in worker processes and hand each outcome back to the main process, which writes it to the store at
once. A job that raises, crashes its worker (a segfault in SUMO, an out-of-memory kill) or runs past the timeout
is recorded as failed with the reason, and the sweep goes on. The local pool is pebble's, which kills and replaces
a worker whose job times out (the standard library's pool cannot stop a running job).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures import as_completed
from dataclasses import replace

from cosim.core.run import RunResult
from cosim.errors import CosimError
from cosim.sweep.config import Job, SweepConfig
from cosim.sweep.store import ResultStore

BACKENDS = ("local", "ray")


def run_job(job: Job) -> RunResult:
    """One job: the run's result record (metrics, validity, realism, timing)."""
    from cosim.experiment.runner import simulate
    from cosim.scenario import load

    result, _ = simulate(load(job.scenario), job.config)
    return replace(result, metric_details={})  # the store keeps no details: smaller messages between processes


def _timed(job_fn: Callable[[Job], RunResult], job: Job) -> tuple[RunResult, float]:
    t0 = time.perf_counter()
    result = job_fn(job)
    return result, time.perf_counter() - t0


def _reason(err: BaseException) -> str:
    if isinstance(err, CosimError):
        return str(err)
    return f"{type(err).__name__}: {err}".splitlines()[0]


def _run_local(jobs, job_fn, workers: int, timeout: float, on_done) -> None:
    from pebble import ProcessExpired, ProcessPool

    pool = ProcessPool(max_workers=workers, context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.schedule(_timed, args=(job_fn, job), timeout=timeout): job for job in jobs}
        for future in as_completed(futures):
            job = futures[future]
            try:
                result, wall = future.result()
                on_done(job, result, None, wall)
            except FutureTimeout:
                on_done(job, None, f"timeout: still running after {timeout:g} s", timeout)
            except ProcessExpired as err:
                on_done(job, None, f"worker crashed (exit code {err.exitcode})", 0.0)
            except Exception as err:  # the job's own error, with its reason
                on_done(job, None, _reason(err), 0.0)
    except BaseException:
        pool.stop()
        raise
    finally:
        pool.close()
        pool.join()


def _run_ray(jobs, job_fn, workers: int, timeout: float, on_done, address: str | None) -> None:
    try:
        import ray
    except ImportError:
        raise CosimError("--backend ray needs Ray: pip install 'cosim[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    remote = ray.remote(num_cpus=1, max_retries=0)(_timed)
    queue = list(jobs)
    running: dict = {}  # ref -> (job, start time); as many in flight as workers, so a timeout counts from the start
    while queue or running:
        while queue and len(running) < workers:
            job = queue.pop(0)
            running[remote.remote(job_fn, job)] = (job, time.perf_counter())
        ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
        for ref in ready:
            job, _start = running.pop(ref)
            try:
                result, wall = ray.get(ref)
                on_done(job, result, None, wall)
            except ray.exceptions.RayTaskError as err:
                on_done(job, None, _reason(err.cause) if err.cause is not None else str(err).splitlines()[0], 0.0)
            except ray.exceptions.RayError as err:
                on_done(job, None, f"worker crashed: {type(err).__name__}", 0.0)
        now = time.perf_counter()
        for ref, (job, start) in list(running.items()):
            if now - start > timeout:
                ray.cancel(ref, force=True)
                running.pop(ref)
                on_done(job, None, f"timeout: still running after {timeout:g} s", timeout)


def run_sweep(config: SweepConfig, store_path, workers: int = 1, backend: str = "local", address: str | None = None,
              retry_failed: bool = False, progress: bool = True, job_fn: Callable[[Job], RunResult] = run_job) -> dict:
    """Run every job of ``config`` not yet in the store (see :func:`run_jobs`)."""
    return run_jobs(config.jobs(), store_path, config.name, config.timeout_s, workers, backend, address,
                    retry_failed, progress, job_fn)


def run_jobs(jobs: list[Job], store_path, name: str, timeout_s: float, workers: int = 1, backend: str = "local",
             address: str | None = None, retry_failed: bool = False, progress: bool = True,
             job_fn: Callable[[Job], RunResult] = run_job) -> dict:
    """Run every one of ``jobs`` not yet in the store (and the failed ones with ``retry_failed``), claiming them
    first so that a sweep beside this one on the same store runs none of them; counts (``elsewhere``: jobs another
    live sweep holds)."""
    from tqdm import tqdm

    if backend not in BACKENDS:
        raise CosimError(f"unknown backend {backend!r} (expected local or ray)")
    if workers < 1:
        raise CosimError(f"--workers must be at least 1, got {workers}")
    jobs = list({job.key: job for job in jobs}.values())
    store = ResultStore(store_path)
    try:
        todo = store.claim(jobs, retry_failed)
        status = store.status()
        elsewhere = sum(status.get(j.key) == "running" for j in jobs) - len(todo)
        counts = {"jobs": len(jobs), "skipped": len(jobs) - len(todo) - elsewhere, "elsewhere": elsewhere, "done": 0,
                  "failed": 0}
        bar = tqdm(total=len(todo), desc=f"sweep {name}", unit="job", disable=not progress, smoothing=0.1)

        def on_done(job: Job, result: RunResult | None, error: str | None, wall: float) -> None:
            store.record(job, result, error, wall)
            counts["failed" if error else "done"] += 1
            bar.set_postfix(failed=counts["failed"], refresh=False)
            bar.update()

        if todo:
            if backend == "local":
                _run_local(todo, job_fn, workers, timeout_s, on_done)
            else:
                _run_ray(todo, job_fn, workers, timeout_s, on_done, address)
        bar.close()
    finally:
        try:
            store.release()
        finally:
            store.close()
    return counts
