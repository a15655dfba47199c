"""Error types of gsom_env. Every message names the field, file, row or column and the fix.

``GsomError`` is the base; it is a ``ValueError`` so callers that catch bad input as
``ValueError`` keep working. The CLI turns any of them into one line ``error: ...`` (exit 2).
"""

from __future__ import annotations

__all__ = ["GsomError", "UnsafeFileError", "OutputError", "ResourceError", "FileFormatError", "TableError"]


class GsomError(ValueError):
    """Bad input to gsom_env; the message says what is wrong and how to fix it."""


class UnsafeFileError(GsomError):
    """A file that could only be read by unpickling it (running any code it carries), without
    the user's opt-in (``trust_pickle=True`` / ``--trust-pickle``)."""


class OutputError(GsomError):
    """An output that would overwrite an input, or an existing result without ``--force``."""


class ResourceError(GsomError):
    """A request whose arrays would not fit in memory (refused before allocating)."""


class FileFormatError(GsomError):
    """A file that exists but is not in the expected format (corrupt, truncated, wrong kind)."""


class TableError(GsomError):
    """A table (trajectory, drivers, cells) with a bad value: the message names the file, the row
    (0-based data row, as pandas numbers them), the column and the fix."""
