"""Job functions for the sweep's reliability tests (importable by spawned workers and Ray)."""

import os
import time

from cosim.sweep.execute import run_job


def misbehaving_job(job):
    """Crash the worker for scenarios named crash-*, hang for hang-*, otherwise the real job."""
    name = os.path.basename(job.scenario)
    if name.startswith("crash-"):
        os._exit(3)
    if name.startswith("hang-"):
        time.sleep(600)
    return run_job(job)


def slow_job(job):
    """The real job, slowed down so that a test can kill the sweep while it runs."""
    time.sleep(1.0)
    return run_job(job)


def failing_job(job):
    """Every job fails at once (a sweep whose set-up is broken)."""
    raise RuntimeError("deliberate failure")
