"""The bytes of a photometric file: one reader for IES and EULUMDAT, within the size budget."""
from __future__ import annotations

import os

from ..errors import ProfileError
from ..guards import file_size, ies_byte_limit, read_regular

#: The CLI flag that raises the table-size budget, named in the errors.
LIMIT_FLAG = "--max-ies-values"


def profile_bytes(source, name, max_values: int, error=ProfileError) -> tuple[bytes, str | None]:
    """(data, label) of a profile given as a path (a regular file) or as bytes.

    label : ``name``, else the path (None for bytes without a name), for messages and
    ``profile.path``. Files larger than :func:`ies_bake.guards.ies_byte_limit` of ``max_values``
    are refused before they are read; ``error`` (a ProfileError class) carries the file and reason.
    """
    limit = ies_byte_limit(max_values)
    if isinstance(source, (bytes, bytearray, memoryview)):
        data, label = bytes(source), name
        size = len(data)
    else:
        path = os.fspath(source)
        label = name or path
        size, data = file_size(path), None
    if size is not None and size > limit:
        raise error(label, None, f"file is {size} bytes, more than the {limit} bytes allowed for tables of up "
                                 f"to {max_values} values; raise the limit with {LIMIT_FLAG}")
    if data is None:
        try:
            data = read_regular(path, limit + 1)
        except OSError as e:
            raise error(label, None, f"cannot read file: {e.strerror or e}") from None
        if len(data) > limit:  # grew since the size check
            raise error(label, None, f"file is more than the {limit} bytes allowed; raise the limit with {LIMIT_FLAG}")
    return data, label
