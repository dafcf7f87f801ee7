"""One error type for every malformed scene file: it names the file, where, what is wrong and the fix."""
from __future__ import annotations

from pathlib import Path


class SceneFormatError(ValueError):
    """A scene file that cannot be read as its format says.

    The message reads `<file>:<where>: <what is wrong>` and, where one is known, the fix.
    """

    def __init__(self, path: str | Path, where: str, what: str, fix: str = ""):
        self.path, self.where, self.what, self.fix = str(path), where, what, fix
        msg = f"{path}: {where}: {what}" if where else f"{path}: {what}"
        if fix:
            msg += f" ({fix})"
        super().__init__(msg)
