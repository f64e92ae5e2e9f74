"""User-facing errors: one line, exit code 2, no traceback."""

from __future__ import annotations


class InputError(Exception):
    """Bad user input (file, option, scene description).

    The message is the whole story for the user: say where (file and line, or option) and what
    was wrong. ``dlsm.cli.main`` prints it on one line and exits with code 2.
    """

    exit_code = 2

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None) -> None:
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{message}")
        self.path = path
        self.line = line
