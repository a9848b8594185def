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
