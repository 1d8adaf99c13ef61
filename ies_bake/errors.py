"""Error types for bad input. Each carries the file, the place in it and the reason.

The CLI prints ``str(error)`` as one line and exits with status 2; internal bugs are other
exception types and exit 1.
"""
from __future__ import annotations

import os
import re

# C0 controls (newlines included: a message is one line), DEL and the C1 controls. Text copied
# from a file (names, extension strings) must not drive the user's terminal (ESC sequences, BEL).
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f]")


def printable(text) -> str:
    """``str(text)`` with every control character written as a visible escape (``\\x1b``,
    ``\\n``, ``\\x07``), so it is safe to print on a terminal and stays on one line."""
    def esc(m):
        c = m.group(0)
        return {"\n": "\\n", "\r": "\\r", "\t": "\\t"}.get(c, f"\\x{ord(c):02x}")

    return _CONTROL.sub(esc, str(text))


class IesBakeError(Exception):
    """Base class: a problem with the user's input or settings, not a bug.

    Attributes
    ----------
    path : str or None
        The file the problem is in (as given by the user), or None for in-memory data.
    where : str or None
        The place: ``"line 12"`` for text files, a JSON pointer such as
        ``"/nodes/3/extensions/EXT_lights_ies/light"`` for glTF, or an option name.
    reason : str
        What is wrong, in words.
    """

    def __init__(self, path: str | os.PathLike | None, where: str | None, reason: str):
        self.path = None if path is None else os.fspath(path)
        self.where = where
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.path, self.where) if p]
        return printable(": ".join(parts + [str(self.reason)]))

    def __reduce__(self):  # keep pickling (multiprocessing) working with the custom __init__
        return (self.__class__, (self.path, self.where, self.reason))


class ProfileError(IesBakeError):
    """A malformed or unsupported photometric file (IES LM-63 or EULUMDAT). ``line`` is 1-based, or None."""

    def __init__(self, path, line: int | None, reason: str):
        self.line = line
        super().__init__(path, None if line is None else f"line {line}", reason)

    def __reduce__(self):
        return (self.__class__, (self.path, self.line, self.reason))


class IESParseError(ProfileError):
    """A malformed or unsupported IES LM-63 file (or an in-memory profile that cannot be one)."""


class LDTParseError(ProfileError):
    """A malformed or unsupported EULUMDAT (.ldt) file."""


class GltfError(IesBakeError):
    """A malformed or unsafe glTF/GLB asset. ``pointer`` is an RFC 6901 JSON pointer."""

    def __init__(self, path, pointer: str | None, reason: str):
        self.pointer = pointer
        super().__init__(path, pointer, reason)

    def __reduce__(self):
        return (self.__class__, (self.path, self.pointer, self.reason))


class BakeError(IesBakeError):
    """Settings that cannot be honoured (bad option value, no OpenCL device, ...)."""
