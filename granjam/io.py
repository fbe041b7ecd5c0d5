"""Packings to files other tools read: extended XYZ (ASE, OVITO) and LAMMPS text dumps.

See docs/design.md, "Packings, status and provenance".

Both writers take the arrays of a kept configuration (granjam.protocol.Configuration):
pos (N, 3) in r_L, wrapped into [0, box); radius (N,) in r_L; species (N,) int8 (0 large,
1 small); box, the cubic periodic edge in r_L; q6 (N,), the per-particle q_6 over all
contacts (paper eq. 3 before the average). Floats are written with 17 significant
digits, so a file read back gives the stored values exactly.

    extended XYZ   Lattice of the cubic box, pbc="T T T", Properties species:S:1:pos:R:3:
                   radius:R:1:q6:R:1 and the run's metadata as key=value pairs on the
                   comment line. species are element symbols because ASE accepts no
                   other names: Xe for large, Ne for small (SPECIES_SYMBOLS).
    LAMMPS dump    ITEM: ATOMS id type radius x y z q6 (type 1 large, 2 small; id from 1),
                   box bounds 0 .. box, pp pp pp; read back by `python -m granjam.analyze`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

#: element symbols written as extended-XYZ species (large, small)
SPECIES_SYMBOLS = ("Xe", "Ne")
#: export formats by name
FORMATS = ("extxyz", "lammps-dump")


def _check(pos, radius, species, box, q6):
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    n = pos.shape[0]
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    if radius.shape != (n,):
        raise ValueError(f"radius: expected shape ({n},), got {radius.shape}")
    species = np.asarray(species)
    if species.shape != (n,):
        raise ValueError(f"species: expected shape ({n},), got {species.shape}")
    if not np.isin(species, (0, 1)).all():
        raise ValueError(f"species: values must be 0 (large) or 1 (small), got {sorted(set(species.tolist()))[:5]}")
    box = float(box)
    if not (math.isfinite(box) and box > 0.0):
        raise ValueError(f"box: must be a finite edge length > 0, got {box}")
    if not (np.isfinite(pos).all() and np.isfinite(radius).all() and (radius > 0).all()):
        raise ValueError("pos, radius: must be finite, radius > 0")
    if q6 is not None:
        q6 = np.ascontiguousarray(q6, dtype=np.float64)
        if q6.shape != (n,):
            raise ValueError(f"q6: expected shape ({n},), got {q6.shape}")
    return pos, radius, species.astype(np.int64), box, q6


def _info_value(value) -> str:
    if isinstance(value, bool):
        return "T" if value else "F"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    text = str(value)
    if any(c in text for c in ' ="\n'):
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'
    return text


def write_extxyz(path, pos, radius, species, box, q6=None, info: dict | None = None,
                 symbols: tuple[str, str] = SPECIES_SYMBOLS) -> Path:
    """Write one frame of extended XYZ (module docstring), atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder is created.
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    species : numpy.ndarray
        (N,) integers, 0 large and 1 small.
    box : float
        Edge of the cubic periodic box in r_L.
    q6 : numpy.ndarray or None
        (N,) float64 per-particle q_6 (paper eq. 3 before the average); None leaves the column out.
    info : dict or None
        Extra key=value pairs of the comment line (str, int, float or bool values; keys
        plain words other than Lattice, Properties and pbc).
    symbols : tuple of str
        Element symbols of (large, small) particles (default SPECIES_SYMBOLS, Xe and Ne).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, non-finite values, species other than 0 and 1, or a
        reserved or malformed info key.
    """
    pos, radius, species, box, q6 = _check(pos, radius, species, box, q6)
    keys = dict(info or {})
    for reserved in ("Lattice", "Properties", "pbc"):
        if reserved in keys:
            raise ValueError(f"info: {reserved!r} is written by write_extxyz itself")
    for key in keys:
        if not key or any(c in key for c in ' ="\n'):
            raise ValueError(f"info: key {key!r} must be a plain word")
    props = "species:S:1:pos:R:3:radius:R:1" + (":q6:R:1" if q6 is not None else "")
    lattice = f"{box!r} 0.0 0.0 0.0 {box!r} 0.0 0.0 0.0 {box!r}"
    comment = f'Lattice="{lattice}" Properties={props} pbc="T T T"'
    comment += "".join(f" {k}={_info_value(v)}" for k, v in keys.items())
    names = np.asarray(symbols, dtype=object)[species]
    columns = [pos[:, 0], pos[:, 1], pos[:, 2], radius] + ([q6] if q6 is not None else [])
    lines = [str(pos.shape[0]), comment]
    values = np.column_stack(columns)
    lines += [name + " " + " ".join(f"{v:.17g}" for v in row) for name, row in zip(names, values)]
    return _write(path, "\n".join(lines) + "\n")


def write_lammps_dump(path, pos, radius, species, box, q6=None, step: int = 0) -> Path:
    """Write one frame of a LAMMPS text dump, ITEM: ATOMS id type radius x y z [q6], atomically.

    Types are 1 large and 2 small, ids count from 1, the box bounds are 0 .. box in every
    direction, periodic (module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder is created.
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    species : numpy.ndarray
        (N,) integers, 0 large and 1 small.
    box : float
        Edge of the cubic periodic box in r_L.
    q6 : numpy.ndarray or None
        (N,) float64 per-particle q_6 (paper eq. 3 before the average); None leaves the column out.
    step : int
        The ITEM: TIMESTEP value.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, non-finite values or species other than 0 and 1.
    """
    pos, radius, species, box, q6 = _check(pos, radius, species, box, q6)
    n = pos.shape[0]
    header = [
        "ITEM: TIMESTEP", str(int(step)), "ITEM: NUMBER OF ATOMS", str(n), "ITEM: BOX BOUNDS pp pp pp",
        *([f"0 {box:.17g}"] * 3), "ITEM: ATOMS id type radius x y z" + (" q6" if q6 is not None else ""),
    ]
    rows = []
    for i in range(n):
        row = f"{i + 1} {species[i] + 1} {radius[i]:.17g} {pos[i, 0]:.17g} {pos[i, 1]:.17g} {pos[i, 2]:.17g}"
        rows.append(row + (f" {q6[i]:.17g}" if q6 is not None else ""))
    return _write(path, "\n".join(header + rows) + "\n")


def write_configuration(path, config, fmt: str, info: dict | None = None) -> Path:
    """Write a kept configuration as extended XYZ or a LAMMPS text dump.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder is created.
    config : granjam.protocol.Configuration
        A kept configuration, or any object with pos, radius, species, box and q6; its
        label, branch and phi (when it has them) join the extended-XYZ comment line.
    fmt : str
        "extxyz" or "lammps-dump" (FORMATS).
    info : dict or None
        Extra extended-XYZ key=value pairs (`write_extxyz`); not written to a LAMMPS dump.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown fmt, or as the writer of that format.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format: must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "extxyz":
        meta = {"label": getattr(config, "label", None), "branch": getattr(config, "branch", None),
                "phi": getattr(config, "phi", None)}
        meta = {k: v for k, v in meta.items() if v is not None} | dict(info or {})
        return write_extxyz(path, config.pos, config.radius, config.species, config.box, config.q6, info=meta)
    return write_lammps_dump(path, config.pos, config.radius, config.species, config.box, config.q6)


def _write(path, text: str) -> Path:
    """Write text to path through a temporary file in the same folder (never a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


__all__ = ["SPECIES_SYMBOLS", "FORMATS", "write_extxyz", "write_lammps_dump", "write_configuration"]
