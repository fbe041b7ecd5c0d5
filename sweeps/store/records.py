"""A run's records in the store: its status.json (typed RunStatus) and its checkpoint file.

status.json is the source of truth of a run (written last, atomically, by the worker);
every reader comes through load_status / read_status, so a file that is not a run record
counts as missing everywhere. Checkpoints are .npz files of numpy arrays.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sweeps.store.files import _json_type, _write_atomic
from sweeps.store.layout import RUN_FIELDS, checkpoint_path, status_path


class RunStatusError(ValueError):
    """A runs/<run_id>/status.json that is not a run record (the message says what is wrong)."""



#: numeric fields of a run record: a number or null where present
_NUMERIC_FIELDS = RUN_FIELDS + ("rebuilds", "n_large", "n_small", "write_s", "checkpoints_written")


@dataclass(frozen=True)
class RunStatus:
    """A run's status record (runs/<run_id>/status.json), validated by from_dict.

    run_id : the run; status : "done", "failed", "damaged" or what a later tool writes;
    reason : why it is not done ("" when done; None when the record has none); files :
    {store-relative path: (size in bytes, zlib.crc32)} of every file a done run wrote, None
    for records written before checksums; record : every field as stored (these included).
    """

    run_id: str
    status: str
    reason: str | None = None
    files: Mapping[str, tuple[int, int]] | None = None
    record: Mapping[str, object] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        """Whether the record says the run is done (its files still to be checked: check_run_files)."""
        return self.status == "done"

    @property
    def started(self) -> str | None:
        """ISO time the run's last attempt started, where recorded."""
        return _text(self.record.get("started"))

    @property
    def finished(self) -> str | None:
        """ISO time the run's last attempt finished, where recorded."""
        return _text(self.record.get("finished"))

    @property
    def wall_s(self) -> float | None:
        """Wall-clock seconds of the run's protocol, where recorded."""
        return _number(self.record.get("wall_s"))

    @property
    def cpu_s(self) -> float | None:
        """CPU seconds of the run's protocol, where recorded (None for runs stored before cpu_s)."""
        return _number(self.record.get("cpu_s"))

    def to_dict(self) -> dict:
        """The record as status.json holds it (a new dict; the run_id filled in where it had none)."""
        return {**self.record, "run_id": self.run_id, "status": self.status}

    @classmethod
    def from_dict(cls, data, run_id: str | None = None) -> RunStatus:
        """Validate a parsed status.json; RunStatusError names what is wrong.

        run_id : the run the file belongs to (its folder): a record naming another run is
        refused, one naming none gets it. A record needs a non-empty "status" string;
        "run_id" and "reason" are strings, "files" maps paths to [size, crc32] (non-negative
        integers), the numeric fields (steps, dt, wall_s, ...) are numbers or null, where present.
        """
        if not isinstance(data, dict):
            raise RunStatusError(f"not a run record: a JSON {_json_type(data)}, not an object")
        state = data.get("status")
        if not isinstance(state, str) or not state:
            raise RunStatusError("not a run record: no 'status' string" if "status" not in data
                                 else f"not a run record: 'status' is {state!r}, not a non-empty string")
        rid = data.get("run_id", run_id)
        if not isinstance(rid, str) or not rid:
            raise RunStatusError(f"'run_id' is {rid!r}, not a run id")
        if run_id is not None and rid != run_id:
            raise RunStatusError(f"the record is run {rid}'s, not run {run_id}'s")
        reason = data.get("reason")
        if reason is not None and not isinstance(reason, str):
            raise RunStatusError(f"'reason' is a JSON {_json_type(reason)}, not a string")
        files = data.get("files")
        if files is not None:
            if not isinstance(files, dict):
                raise RunStatusError(f"'files' is a JSON {_json_type(files)}, not an object")
            for name, digest in files.items():
                if not (isinstance(digest, (list, tuple)) and len(digest) == 2
                        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in digest)):
                    raise RunStatusError(f"'files' entry {name!r} is {digest!r}, not [size, crc32]")
            files = {name: (int(size), int(crc)) for name, (size, crc) in files.items()}
        for name in _NUMERIC_FIELDS:
            value = data.get(name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise RunStatusError(f"{name!r} is {value!r}, not a number")
        return cls(run_id=rid, status=state, reason=reason, files=files, record=dict(data))


def _text(value) -> str | None:
    return None if value is None else str(value)


def _number(value) -> float | None:
    return None if value is None else float(value)


def load_status(path, run_id: str) -> RunStatus | None:
    """The validated status record of a run; None when it has none (never run, or still running).

    Raises RunStatusError, naming the file, when status.json exists but is not a run record
    (not UTF-8, not JSON, not an object, no status string, another run's record, ...).
    """
    file = status_path(path, run_id)
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise RunStatusError(f"{file}: unreadable ({err.strerror or err})") from None
    try:
        return RunStatus.from_dict(json.loads(raw.decode("utf-8")), run_id)
    except UnicodeDecodeError:
        raise RunStatusError(f"{file}: not UTF-8 text") from None
    except json.JSONDecodeError as err:
        raise RunStatusError(f"{file}: not JSON ({err})") from None
    except RunStatusError as err:
        raise RunStatusError(f"{file}: {err}") from None


def status_problem(path, run_id: str) -> str | None:
    """Why run_id's status.json is not a run record (it counts as missing), or None (absent or valid)."""
    try:
        load_status(path, run_id)
    except RunStatusError as err:
        return str(err)
    return None


def read_status(path, run_id: str) -> dict | None:
    """The status record of a run as a dict (RunStatus.to_dict), or None when it has none.

    Every reader of status.json comes here: a file that is not a run record (status_problem
    says why) is None too, so the run counts as missing everywhere and a sweep redoes it.
    """
    try:
        record = load_status(path, run_id)
    except RunStatusError:
        return None
    return None if record is None else record.to_dict()



def save_checkpoint(path, run_id: str, state: dict) -> None:
    """Persist a protocol checkpoint (dict of numpy arrays) atomically as .npz."""
    arrays = {k: np.asarray(v) for k, v in state.items()}
    _write_atomic(checkpoint_path(path, run_id), lambda handle: np.savez(handle, **arrays), mode="wb")


def load_checkpoint(path, run_id: str) -> dict | None:
    """The last checkpoint of a run as a dict of arrays, or None (absent or unreadable)."""
    file = checkpoint_path(path, run_id)
    if not file.exists():
        return None
    try:
        with np.load(file, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception:  # noqa: BLE001 - a corrupt checkpoint only costs a restart from zero
        return None


def remove_checkpoint(path, run_id: str) -> None:
    """Delete a run's checkpoint (it is done), if it has one."""
    checkpoint_path(path, run_id).unlink(missing_ok=True)


def reject_checkpoint(path, run_id: str) -> Path | None:
    """Set a run's checkpoint aside as checkpoints/<run_id>.rejected-<n>.npz (n: the first free
    number from 1), so that the run starts from the beginning and the file stays for a look.
    Returns the new path, or None when the run has no checkpoint."""
    file = checkpoint_path(path, run_id)
    n = 1
    while (target := file.with_name(f"{run_id}.rejected-{n}.npz")).exists():
        n += 1
    try:
        os.replace(file, target)
    except FileNotFoundError:
        return None
    return target

