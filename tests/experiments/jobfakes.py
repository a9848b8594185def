"""Job functions for the sweep's worker tests: importable by a spawned worker process (the tests
folder is on sys.path, which spawn passes on)."""

import os

from clasp_perception.experiments.types import JobRecord


def crash_on_seed_1(job, settings, out):
    """A worker that dies (exit code 3) on seed 1, and otherwise answers with one fake row."""
    if job.seed == 1:
        os._exit(3)
    record = JobRecord(**vars(job), **settings.job_settings(job), status="done", error=None, seconds=0.0)
    return {"record": record, "rows": [[job.scene, str(job.seed), job.method]]}
