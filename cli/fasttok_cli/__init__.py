"""The ``fasttok`` command-line front end (typer)."""
