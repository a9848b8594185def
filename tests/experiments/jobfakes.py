"""Job functions for the sweep's worker tests: importable by a spawned worker process (the tests
folder is on sys.path, which spawn passes on)."""

import os


def crash_on_seed_1(job, settings, out):
    """A worker that dies (exit code 3) on seed 1, and otherwise answers with one fake row."""
    if job.seed == 1:
        os._exit(3)
    record = {"scene": job.scene, "seed": job.seed, "method": job.method, "status": "done", "error": None}
    return {"record": record, "rows": [[job.scene, str(job.seed), job.method]]}
