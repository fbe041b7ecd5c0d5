"""`python -m sweeps.archive STORE OUT.zip` and `--extract OUT.zip STORE`: a whole study store as one file.

The archive is a zip whose members are the store's files under their store-relative
paths, so zarr's ``ZipStore`` reads the Zarr hierarchy in it as it is::

    xarray.open_zarr(zarr.storage.ZipStore("OUT.zip", mode="r"))

(zarr 3 takes a plain string path for a folder, so ``xarray.open_zarr("OUT.zip")`` finds
no group; ``xarray.open_zarr("zip://::OUT.zip")`` through fsspec works too.)

What it holds: the Zarr data, every runs/<run_id>/ folder (status.json, configurations/,
fine/), checkpoints/, reductions/, refinement.json, any other file of the store; not the
lock (sweep.lock, sweep.lock.json), a stop request (stop-<token>), an attempt's
runs/<run_id>/running.json (the pid and host of this machine) or the temporary file of
an interrupted atomic write. The member MANIFEST lists every other member's size and
sha256; zip's own crc32 covers each member, the manifest too. Zarr chunks (compressed
already) are stored as they are, everything else deflated. Members are sorted and carry a
fixed time stamp, so the same store gives the same archive, byte for byte.

Extraction checks every member against the manifest while writing it into a temporary
folder beside STORE, and renames that folder into place only once all of it is intact:
a damaged or truncated archive leaves nothing at STORE. The extracted store is the
original one, so ``python -m sweeps.run SPEC --store STORE`` skips its done runs and
continues its checkpointed ones from their checkpoints.

``--unfinished`` carries only what is not done: the archive leaves out the done runs'
series chunks and runs/<run_id>/ folders and the store's reductions (made from them), and
holds per-run coordinates rewritten to match, i.e. the store as it would be had those
runs never run; the manifest lists them (done_runs_left_out) and both lines name their
count. It is for a study whose done runs travel otherwise (its ledger) and whose
unfinished runs' checkpoints must fit a small committed file; a sweep on the extracted
store computes the left-out runs again unless told to run only the others.

Exit codes: 0 done, 2 bad input, 3 store conflict (a sweep holds the lock, OUT or STORE
exists), 5 storage error (damaged archive or store, a failed read or write), 130
interrupted.

This module is the command (build_parser, main); its modules do the work: members (the
manifest, what an archive holds), errors, write (archive_store) and extract
(extract_archive).
"""

from __future__ import annotations

import argparse
import signal
import sys

from granjam.provenance import add_version_argument
from sweeps.archive.errors import ArchiveConflict, ArchiveDamaged, ArchiveError, ArchiveInputError, ArchiveSummary
from sweeps.archive.extract import extract_archive
from sweeps.archive.members import COMMIT_LIMIT_BYTES, MANIFEST, archived, store_files
from sweeps.archive.write import archive_store


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.archive",
        description="Write a whole sweep store (Zarr data, run records, checkpoints, reductions, refinement) as one "
        "self-checking zip file, or make a store from one with --extract; a sweep on the extracted store resumes "
        "as on the original. Read the archive with xarray.open_zarr(zarr.storage.ZipStore('OUT.zip', mode='r')). "
        "Exit codes: 0 done, 2 bad input, 3 store conflict, 5 storage error (damaged archive), 130 interrupted.",
    )
    parser.add_argument("source", metavar="SOURCE", help="the store to archive (STORE); with --extract, the archive")
    parser.add_argument("target", metavar="TARGET",
                        help="the archive to write (OUT.zip); with --extract, the new store")
    parser.add_argument("--extract", action="store_true", help="make the store TARGET from the archive SOURCE")
    parser.add_argument("--force", action="store_true", help="replace an existing archive (never a store)")
    parser.add_argument("--unfinished", action="store_true",
                        help="carry only what is not done: leave out the done runs (their data, records and "
                        "configurations) and the reductions, as if those runs had never run; a sweep on the extracted "
                        "store computes them again, so use it where they travel otherwise (a study's ledger)")
    add_version_argument(parser)
    return parser


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _exit_code(err: ArchiveError) -> int:
    """The exit code of a failure: 2 bad input, 3 store conflict, 5 storage error (damaged, a failed read or write)."""
    if isinstance(err, ArchiveInputError):
        return 2
    if isinstance(err, ArchiveConflict):
        return 3
    return 5


def main(argv=None) -> int:
    """The CLI; exit codes: 0 done, 2 bad input, 3 store conflict, 5 storage error, 130 interrupted."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.extract and args.force:
        print("bad input: --force: only for writing an archive; --extract never replaces a store", file=sys.stderr)
        return 2
    if args.extract and args.unfinished:
        print("bad input: --unfinished: only for writing an archive; --extract makes the store the archive holds",
              file=sys.stderr)
        return 2
    saved = signal.signal(signal.SIGTERM, _interrupt)  # a killed command cleans up like a Ctrl-C
    try:
        if args.extract:
            summary = extract_archive(args.source, args.target)
        else:
            summary = archive_store(args.source, args.target, args.force, args.unfinished)
    except ArchiveError as err:
        print(f"{err.label}: {err}", file=sys.stderr)
        return _exit_code(err)
    except KeyboardInterrupt:
        where = f"no store was created at {args.target}" if args.extract else f"{args.target} is unchanged"
        print(f"interrupted: {where}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, saved)
    left = (f"; {len(summary.left_out)} done run(s) left out (written with --unfinished): a sweep on the store "
            "computes them again" if args.extract else f", {len(summary.left_out)} done run(s) left out"
            ) if summary.left_out else ""
    if args.extract:
        print(f"extracted {summary.files} files ({summary.data_bytes / 1e6:.3g} MB) of {summary.archive} "
              f"to {summary.store}{left}")
    else:
        if summary.archive_bytes > COMMIT_LIMIT_BYTES:
            print(f"note: {summary.archive} is {summary.archive_bytes / 1e6:.3g} MB, above the "
                  f"{COMMIT_LIMIT_BYTES / 1e6:g} MB meant for committing it", file=sys.stderr)
        print(f"archived {summary.files} files ({summary.archive_bytes / 1e6:.3g} MB) of {summary.store} "
              f"to {summary.archive}{left}")
    return 0


__all__ = [
    "COMMIT_LIMIT_BYTES",
    "MANIFEST",
    "ArchiveConflict",
    "ArchiveDamaged",
    "ArchiveError",
    "ArchiveInputError",
    "ArchiveSummary",
    "archive_store",
    "archived",
    "build_parser",
    "extract_archive",
    "main",
    "store_files",
]
