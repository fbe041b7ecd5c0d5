"""Calibration data: the measured tables the model reads, as package data files (granjam/data/*.json).

Each file is one calibration, written by its script under studies/calibration/ (never by
hand), so that no constant of granjam is a copy of a result:

==================  ===========================================  ==============================================
file                read by                                      written by
==================  ===========================================  ==============================================
skin.json           params.SKIN_TABLE (default_skin)             studies/calibration/skin_table.py
phi_bounds.json     params.BOUNDS_* (default_phi_bounds)         studies/calibration/phi_bounds_prescan.py
cpu_cost.json       cost.CALIBRATION, SAMPLE_S, QS_CALIBRATION,  studies/calibration/cpu_cost_calibration.py
                    QS_SAMPLE_S, COMPILE_S
qs_cost_table.json  cost.QS_FIRE_STEPS, QS_N_EXPONENT            studies/calibration/qs_cost_table.py
fire_tolerance.json cost.QS_FORCE_TOL_RATIOS (fire_step_ratio)   studies/calibration/fire_tolerance.py
==================  ===========================================  ==============================================

A file is a JSON object: "name", "description" (what the values are, with units),
"command" (the command that wrote the file), "record" (the measurements it was derived
from, with the commands that measured them) and "values" (what the model reads). `load`
reads a file once (importlib.resources, so an installed or editable package alike) and
checks it; a missing, unreadable or malformed file raises CalibrationError naming it.
`write` is the scripts' side: it checks the values the same way before writing.
"""

from __future__ import annotations

import functools
import json
import math
from importlib import resources
from pathlib import Path

#: the calibrations, by name: the file under granjam/data/ is NAME.json
NAMES = ("skin", "phi_bounds", "cpu_cost", "qs_cost_table", "fire_tolerance")

#: keys of every calibration file
FILE_KEYS = ("name", "description", "command", "record", "values")

#: columns of a row of the quasi-static table (cost.QS_FIRE_STEPS)
QS_COLUMNS = ("protocol", "delta", "x_s", "n", "fire_steps_per_minimisation", "bisection_points",
              "seconds_per_particle_step", "runs")


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or malformed; the message names the file."""


def data_file(name: str) -> str:
    """The package-relative path of calibration `name`'s file ("granjam/data/NAME.json")."""
    return f"granjam/data/{name}.json"


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _require(condition: bool, where: str, message: str) -> None:
    if not condition:
        raise CalibrationError(f"{where}: {message}")


def _pairs(values, key: str, where: str) -> None:
    """values[key] is a non-empty list of [delta, value] with delta increasing."""
    rows = values.get(key)
    _require(isinstance(rows, list) and len(rows) > 0, where, f"{key!r} must be a non-empty list of [delta, s]")
    _require(all(isinstance(r, list) and len(r) == 2 and all(map(_number, r)) for r in rows), where,
             f"{key!r}: every row must be [delta, s] (numbers)")
    _require(all(a[0] < b[0] for a, b in zip(rows, rows[1:])), where, f"{key!r}: delta must increase")


def _check_skin(values: dict, where: str) -> None:
    table = values.get("table")
    _require(isinstance(table, list) and len(table) > 0, where, "'table' must be a non-empty list")
    _require(all(isinstance(r, list) and len(r) == 3 and all(map(_number, r)) and r[2] > 0 for r in table), where,
             "'table': every row must be [delta, x_s, skin > 0]")
    _require(any(r[0] == 1.0 or r[1] == 0.0 for r in table), where,
             "'table' needs a one-species row (delta 1 or x_s 0)")


def _check_phi_bounds(values: dict, where: str) -> None:
    for key in ("delta", "x_s"):
        axis = values.get(key)
        _require(isinstance(axis, list) and len(axis) >= 2 and all(map(_number, axis)), where,
                 f"{key!r} must be a list of at least 2 numbers")
        _require(all(a < b for a, b in zip(axis, axis[1:])), where, f"{key!r} must increase")
    shape = (len(values["delta"]), len(values["x_s"]))
    for key in ("phi_0", "phi_max"):
        table = values.get(key)
        _require(isinstance(table, list) and len(table) == shape[0]
                 and all(isinstance(r, list) and len(r) == shape[1] and all(map(_number, r)) for r in table), where,
                 f"{key!r} must be a {shape[0]} x {shape[1]} table of numbers (rows delta, columns x_s)")
    _require(all(a < b for r0, r1 in zip(values["phi_0"], values["phi_max"]) for a, b in zip(r0, r1)), where,
             "phi_0 must lie below phi_max at every node")


def _check_cpu_cost(values: dict, where: str) -> None:
    _pairs(values, "calibration", where)
    _pairs(values, "qs_calibration", where)
    for key in ("sample_s", "qs_sample_s"):
        _require(_number(values.get(key)) and values[key] > 0, where, f"{key!r} must be a number > 0")
    compile_s = values.get("compile_s")
    _require(isinstance(compile_s, dict) and set(compile_s) == {"dynamic", "quasistatic"}
             and all(map(_number, compile_s.values())), where,
             "'compile_s' must be {\"dynamic\": s, \"quasistatic\": s}")


def _check_qs_cost_table(values: dict, where: str) -> None:
    _require(values.get("columns") == list(QS_COLUMNS), where, f"'columns' must be {list(QS_COLUMNS)}")
    table = values.get("table")
    _require(isinstance(table, list) and len(table) > 0, where, "'table' must be a non-empty list")
    _require(all(isinstance(r, list) and len(r) == len(QS_COLUMNS) and isinstance(r[0], str)
                 and all(map(_number, r[1:])) for r in table), where,
             f"'table': every row must be [{', '.join(QS_COLUMNS)}] (a protocol, then numbers)")
    _require(_number(values.get("n_exponent")), where, "'n_exponent' must be a number")


def _check_fire_tolerance(values: dict, where: str) -> None:
    reference = values.get("reference_force_tol")
    _require(_number(reference) and reference > 0, where, "'reference_force_tol' must be a number > 0")
    table = values.get("table")
    _require(isinstance(table, list) and len(table) > 0, where, "'table' must be a non-empty list")
    _require(all(isinstance(r, list) and len(r) == 4 and all(map(_number, r)) and r[0] > reference and r[1] >= 2
                 and r[2] > 0 and r[3] >= 1 for r in table), where,
             "'table': every row must be [force_tol > reference_force_tol, n >= 2, ratio > 0, seeds >= 1]")


_CHECKS = {"skin": _check_skin, "phi_bounds": _check_phi_bounds, "cpu_cost": _check_cpu_cost,
           "qs_cost_table": _check_qs_cost_table, "fire_tolerance": _check_fire_tolerance}


def check(name: str, document, where: str | None = None) -> dict:
    """Check a calibration document (the parsed JSON of a file) and return it.

    Parameters
    ----------
    name : str
        The calibration, one of NAMES.
    document : object
        The parsed file.
    where : str, optional
        How error messages name the file (default: its package path).

    Returns
    -------
    dict
        `document`, unchanged.

    Raises
    ------
    CalibrationError
        When a key is missing or a value has the wrong form, naming the file and the key.
    """
    if name not in _CHECKS:
        raise CalibrationError(f"no calibration {name!r} (known: {', '.join(NAMES)})")
    where = where or data_file(name)
    _require(isinstance(document, dict), where, "must hold a JSON object")
    missing = [key for key in FILE_KEYS if key not in document]
    _require(not missing, where, f"missing key(s) {', '.join(missing)}")
    _require(document["name"] == name, where, f"'name' is {document['name']!r}, expected {name!r}")
    _require(isinstance(document["values"], dict), where, "'values' must be a JSON object")
    _CHECKS[name](document["values"], where)
    return document


@functools.cache
def load(name: str) -> dict:
    """The checked document of calibration `name` (granjam/data/NAME.json), read once per process.

    Parameters
    ----------
    name : str
        One of NAMES.

    Returns
    -------
    dict
        The whole file: name, description, command, record and values. Treat it as read-only
        (it is cached).

    Raises
    ------
    CalibrationError
        When the file is missing, is not JSON or is malformed (see `check`).
    """
    if name not in NAMES:
        raise CalibrationError(f"no calibration {name!r} (known: {', '.join(NAMES)})")
    where = data_file(name)
    try:
        text = resources.files("granjam").joinpath("data", f"{name}.json").read_text(encoding="utf-8")
    except OSError as err:
        raise CalibrationError(f"{where}: cannot read the calibration file ({err}); reinstall the package or "
                               "rerun its calibration script") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as err:
        raise CalibrationError(f"{where}: not valid JSON ({err})") from None
    return check(name, document, where)


def values(name: str) -> dict:
    """The "values" of calibration `name` (`load`)."""
    return load(name)["values"]


def write(path, name: str, values: dict, *, command: str, description: str, record: dict) -> dict:
    """Write a calibration file, checked as `load` checks it; the scripts' one way to write one.

    Parameters
    ----------
    path : str or Path
        Where to write (granjam/data/NAME.json of the source tree for the package's own).
    name : str
        The calibration, one of NAMES.
    values : dict
        What the model reads (see each calibration's check).
    command : str
        The command that wrote the file.
    description : str
        What the values are, with units.
    record : dict
        The measurements the values come from: at least {"file": path of the record,
        "commands": the commands that measured it}.

    Returns
    -------
    dict
        The document written.

    Raises
    ------
    CalibrationError
        When the values are malformed; nothing is written then.
    """
    document = {"name": name, "description": description, "command": command, "record": record,
                "values": values}
    path = Path(path)
    check(name, json.loads(json.dumps(document)), str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(document) + "\n", encoding="utf-8")
    return document


def dumps(value, indent: int = 0) -> str:
    """JSON text of `value`, one key per line and each list of numbers or strings on one line (a
    table row reads as a row, and a change of a value is a one-line diff); `json.loads` gives `value` back."""
    pad = " " * (indent + 1)
    if isinstance(value, dict) and value:
        items = [f"{pad}{json.dumps(str(key))}: {dumps(item, indent + 1)}" for key, item in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    if isinstance(value, list) and any(isinstance(item, (dict, list)) for item in value):
        return "[\n" + ",\n".join(pad + dumps(item, indent + 1) for item in value) + "\n" + " " * indent + "]"
    return json.dumps(value)


__all__ = ["NAMES", "QS_COLUMNS", "CalibrationError", "data_file", "check", "load", "values", "write", "dumps"]
