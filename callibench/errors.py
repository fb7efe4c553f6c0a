"""Exceptions shared across the package (kept out of cli.py so that `python -m callibench.cli`,
which loads cli.py a second time as __main__, still catches the same class)."""


class CliError(Exception):
    """An error meant for the user: printed as one line by the CLI, exit status 2."""


class ResultsBusyError(RuntimeError):
    """Another process is appending to the same results file (see ``atomic.run_lock``);
    printed as one line by the CLI, exit status 2."""
