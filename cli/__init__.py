"""The ``clasp`` command line: a thin typer layer over the library (installed as clasp_perception.cli)."""
