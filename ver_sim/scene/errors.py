"""One error type for every malformed scene file: it names the file, where, what is wrong and the fix."""
from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """The base of every error a user can fix: a bad file, flag, config or setting. Scripts print it as one
    line on stderr and exit with code 2 (`ver_sim.cli.run`); any other exception is a bug and keeps its
    traceback."""


class SceneFormatError(InputError):
    """A scene file that cannot be read as its format says.

    The message reads `<file>:<where>: <what is wrong>` and, where one is known, the fix.
    """

    def __init__(self, path: str | Path, where: str, what: str, fix: str = ""):
        self.path, self.where, self.what, self.fix = str(path), where, what, fix
        msg = f"{path}: {where}: {what}" if where else f"{path}: {what}"
        if fix:
            msg += f" ({fix})"
        super().__init__(msg)
