"""Input budgets: what a small file may make ies_bake allocate, and the regular-file rule.

A few hundred bytes of glTF can declare gigabytes of zero-filled accessors, a whole scene of
instances of one large mesh, or lightmaps of 16384^2 texels each; an IES header can declare a
table of millions of values. Each budget below is checked *before* the memory is allocated, the
error names the flag that raises it, and every default is far above what real assets need.

=====================  ==========================  ==============================================
budget (BakeSettings)  CLI flag                    default and what it bounds
=====================  ==========================  ==============================================
max_decoded_mb         ``--max-decoded-mb``        2048 MiB: all glTF accessors decoded, summed
max_triangles          ``--max-triangles``         32 M world triangles (instances x triangles)
max_lightmap_mb        ``--max-lightmap-mb``       4096 MiB: lightmap memory, 32 B per texel
max_ies_values         ``--max-ies-values``        10^6 candela values per IES table (and files
                                                   of at most 32 bytes per allowed value)
=====================  ==========================  ==============================================
"""
from __future__ import annotations

from dataclasses import dataclass
import os
import stat

MIB = 1 << 20

DEFAULT_MAX_DECODED_MB = 2048
DEFAULT_MAX_TRIANGLES = 32_000_000
DEFAULT_MAX_LIGHTMAP_MB = 4096
DEFAULT_MAX_IES_VALUES = 1_000_000
#: Bytes of IES text allowed per candela value the table limit allows (numbers, separators and
#: generous whitespace), plus a fixed allowance for the header and keywords.
IES_BYTES_PER_VALUE = 32
IES_HEADER_BYTES = 1 << 20
#: Host bytes one lightmap texel costs while it is baked and written: the (H*W, 3) float32 sum,
#: the coverage, the dilated copy and the EXR channel copies.
LIGHTMAP_BYTES_PER_TEXEL = 32


@dataclass(frozen=True)
class LoadLimits:
    """Budgets of one scene load (see the module docstring for the defaults and flags).

    max_decoded_bytes : bytes of decoded accessor data, all accessors of the asset together
    max_triangles : world triangles, summed over every mesh instance (node)
    max_ies_values : candela values of one IES table
    """

    max_decoded_bytes: int = DEFAULT_MAX_DECODED_MB * MIB
    max_triangles: int = DEFAULT_MAX_TRIANGLES
    max_ies_values: int = DEFAULT_MAX_IES_VALUES

    @classmethod
    def from_settings(cls, settings) -> "LoadLimits":
        return cls(max_decoded_bytes=int(settings.max_decoded_mb) * MIB, max_triangles=int(settings.max_triangles),
                   max_ies_values=int(settings.max_ies_values))


def ies_byte_limit(max_values: int) -> int:
    """Largest IES file, bytes, read for a table limit of ``max_values`` values."""
    return IES_HEADER_BYTES + IES_BYTES_PER_VALUE * int(max_values)


#: A grids.json or lights.json file larger than this is refused unread (they hold a few KB).
JSON_FILE_BYTES = 64 << 20


class NotRegularFile(OSError):
    """A path that names a FIFO, a device, a socket or a folder where a file's bytes are read."""


def read_regular(path, max_bytes: int | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them (None: all).

    Opened without blocking and checked with ``fstat`` on the open descriptor, so a FIFO or a
    device never blocks the read and a path swapped after a check is still caught. Raises
    :class:`NotRegularFile` (an OSError) for anything but a regular file, OSError otherwise.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(os.fspath(path), flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                    else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
            raise NotRegularFile(0, f"{kind}, not a regular file", os.fspath(path))
        want = st.st_size if max_bytes is None else min(st.st_size, int(max_bytes))
        chunks, got = [], 0
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            while got < want:
                b = f.read(want - got)
                if not b:
                    break
                chunks.append(b)
                got += len(b)
        return b"".join(chunks)
    finally:
        if fd >= 0:
            os.close(fd)


def read_json_file(path, what: str):
    """The JSON document of the small file ``path`` (``what``: "grids file", "lights file"),
    read as a regular file (a FIFO would block) of at most JSON_FILE_BYTES. BakeError naming
    the file, and the line of a syntax error, when it cannot be read, is too large, is not
    UTF-8 or not JSON, or nests too deeply for the parser."""
    import json

    from .errors import BakeError

    try:
        data = read_regular(path, JSON_FILE_BYTES + 1)
    except OSError as e:
        raise BakeError(path, None, f"cannot read the {what}: {e.strerror or e}") from None
    if len(data) > JSON_FILE_BYTES:
        raise BakeError(path, None, f"larger than {JSON_FILE_BYTES >> 20} MiB: not a {what}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise BakeError(path, None, f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise BakeError(path, f"line {e.lineno}", f"not valid JSON: {e.msg}") from None
    except RecursionError:
        raise BakeError(path, None, "not JSON ies_bake can read: nested too deeply") from None


def file_size(path) -> int | None:
    """Size in bytes of a regular file, None for anything else (or a path that cannot be read)."""
    try:
        st = os.stat(os.fspath(path))
    except OSError:
        return None
    return st.st_size if stat.S_ISREG(st.st_mode) else None
