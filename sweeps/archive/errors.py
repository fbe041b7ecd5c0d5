"""The errors of writing and reading an archive and what a finished one moved (ArchiveSummary).

The command (sweeps.archive.main) prints `label: message` as its one line and exits with
2 (ArchiveInputError), 3 (ArchiveConflict) or 5 (any other ArchiveError).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class ArchiveError(RuntimeError):
    """An archive cannot be written or read (exit code 5: a storage error; the subclasses say
    which other failure it is). `label` starts the command's one-line message."""

    label = "storage error"


class ArchiveInputError(ArchiveError):
    """A path that is not a store, not an archive, or cannot be used (exit code 2)."""

    label = "bad input"


class ArchiveConflict(ArchiveError):
    """A sweep holds the store's lock, or the output exists (exit code 3)."""

    label = "refused"


class ArchiveDamaged(ArchiveError):
    """A member of an archive (or a file of the store) is missing, cut short or altered (exit code 5)."""

    label = "damaged"


@dataclass(frozen=True)
class ArchiveSummary:
    """What one archive or extraction moved.

    Parameters
    ----------
    files : int
        Number of store files.
    data_bytes : int
        Their total size in bytes.
    archive_bytes : int
        The size of the archive file in bytes.
    store, archive : pathlib.Path
        The two paths.
    left_out : tuple of str
        The run ids of the done runs the archive leaves out (written with unfinished=True).
    """

    files: int
    data_bytes: int
    archive_bytes: int
    store: Path
    archive: Path
    left_out: tuple = ()


__all__ = ["ArchiveConflict", "ArchiveDamaged", "ArchiveError", "ArchiveInputError", "ArchiveSummary"]
