"""Running the ``clasp`` entry point in-process, as a user's shell would see it."""

from __future__ import annotations

import sys

from clasp_perception.cli import app as cli_app


def run_cli(args, capfd) -> tuple[int, str, str]:
    """Run `clasp ARGS`; (exit code, stdout, stderr) captured at the file-descriptor level."""
    old_argv = sys.argv
    sys.argv = ["clasp", *map(str, args)]
    try:
        cli_app.main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = old_argv
    out, err = capfd.readouterr()
    return code, out, err


def assert_recording_holds(rrd, expected: dict[str, list[str]]) -> None:
    """The .rrd passes `rerun rrd verify` and logs each entity path with each of its archetypes
    ({"/world/camera": ["Pinhole", ...]}), read from `rerun rrd print -v`."""
    import os
    import re
    import subprocess
    from pathlib import Path

    rerun = Path(sys.executable).parent / "rerun"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    verify = subprocess.run([rerun, "rrd", "verify", rrd], capture_output=True, text=True, env=env, timeout=120)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([rerun, "rrd", "print", "-v", rrd], capture_output=True, text=True, env=env, timeout=120)
    assert printed.returncode == 0, printed.stderr
    # one line per chunk: "... - /entity/path - data columns: [/entity/path@Archetype:component ...]"
    chunks = re.findall(r" - (/\S+) - data columns: \[(.*)\]", printed.stdout)
    for entity, archetypes in expected.items():
        logged = " ".join(columns for path, columns in chunks if path == entity)
        for archetype in archetypes:
            assert f"{entity}@{archetype}:" in logged, (entity, archetype)
