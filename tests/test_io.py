"""granjam.io: extended XYZ read by ASE and LAMMPS dumps read by `python -m granjam.analyze`."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from granjam import analyze, io
from granjam.analysis import lattices
from granjam.analysis.contacts import find_contacts
from granjam.analysis.order import q_tilde

ase_io = pytest.importorskip("ase.io")
ROOT = Path(__file__).resolve().parents[1]


def random_packing(n=300, delta=0.4, seed=3):
    """A dense random bidisperse packing with overlaps (contacts of both species), wrapped into the box."""
    rng = np.random.default_rng(seed)
    species = (rng.random(n) < 0.5).astype(np.int8)
    radius = np.where(species == 0, 1.0, delta)
    box = float((np.sum(4 / 3 * np.pi * radius**3) / 0.7) ** (1 / 3))
    pos = rng.random((n, 3)) * box
    pair_i, pair_j, _ = find_contacts(pos, radius, box)
    _, q6 = q_tilde(pos, box, species, pair_i, pair_j)
    return pos, radius, species, box, q6


def test_ase_reads_the_extended_xyz_exactly(tmp_path):
    pos, radius, species, box, q6 = random_packing()
    file = io.write_extxyz(tmp_path / "p.extxyz", pos, radius, species, box, q6,
                           info={"delta": 0.4, "seed": 3, "label": "phi_max", "run_id": "abc", "note": "two words"})
    atoms = ase_io.read(file, format="extxyz")
    np.testing.assert_array_equal(atoms.get_positions(), pos)
    np.testing.assert_array_equal(atoms.arrays["radius"], radius)
    np.testing.assert_array_equal(atoms.arrays["q6"], q6)
    np.testing.assert_array_equal(atoms.cell.array, np.diag([box] * 3))
    assert atoms.pbc.all()
    symbols = np.array(atoms.get_chemical_symbols())
    np.testing.assert_array_equal(symbols == io.SPECIES_SYMBOLS[1], species == 1)
    assert set(symbols) == set(io.SPECIES_SYMBOLS)
    assert atoms.info["delta"] == 0.4 and atoms.info["seed"] == 3 and atoms.info["label"] == "phi_max"
    assert atoms.info["note"] == "two words"


def test_analyze_on_the_dump_equals_analyze_on_the_npz(tmp_path):
    for pos, radius, species, box, q6 in (random_packing(), random_packing(n=64, delta=0.73, seed=5)):
        np.savez(tmp_path / "p.npz", pos=pos, radius=radius, species=species, box=box)
        io.write_lammps_dump(tmp_path / "p.dump", pos, radius, species, box, q6)
        from_npz = analyze.analyze_packing(analyze.load_packing(tmp_path / "p.npz"))
        dumped = analyze.load_packing(tmp_path / "p.dump")
        np.testing.assert_allclose(dumped.pos, pos, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(dumped.species, species)
        assert dumped.box == pytest.approx(box, abs=1e-12)
        from_dump = analyze.analyze_packing(dumped)
        assert from_npz["n_contacts"] > 0 and from_npz["count_small"] > 0
        assert from_dump.keys() == from_npz.keys()
        a, b = dict(flat_items(from_npz)), dict(flat_items(from_dump))
        assert a.keys() == b.keys()
        for key in a:
            if a[key] is None:
                assert b[key] is None, key
            else:
                assert b[key] == pytest.approx(a[key], rel=0, abs=1e-12), key


def flat_items(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from flat_items(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def test_the_dump_has_the_lammps_columns_and_the_cli_reads_it(tmp_path):
    lat = lattices.cscl()
    file = io.write_lammps_dump(
        tmp_path / "cscl.dump", lat.pos, lat.radius, lat.species, lat.box, np.zeros(lat.n), step=7
    )
    lines = file.read_text().splitlines()
    assert lines[:2] == ["ITEM: TIMESTEP", "7"] and lines[8] == "ITEM: ATOMS id type radius x y z q6"
    first = lines[9].split()
    assert first[0] == "1" and first[1] == str(int(lat.species[0]) + 1) and float(first[2]) == lat.radius[0]
    cli = subprocess.run([sys.executable, "-m", "granjam.analyze", str(file), "--json"], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert cli.returncode == 0, cli.stderr
    result = json.loads(cli.stdout)
    assert result["n"] == lat.n and result["n_contacts"] == 27 * 3 + 27 * 8 and result["rattlers"] == 0


@pytest.mark.parametrize("field, change, message", [
    ("pos", lambda a: a[:, :2], "pos: expected shape"),
    ("radius", lambda a: a[:-1], "radius: expected shape"),
    ("species", lambda a: a + 2, "species: values must be 0"),
    ("box", lambda a: -1.0, "box: must be"),
    ("q6", lambda a: a[:3], "q6: expected shape"),
])
def test_bad_arrays_are_refused_naming_the_field(tmp_path, field, change, message):
    pos, radius, species, box, q6 = random_packing(n=80)
    args = {"pos": pos, "radius": radius, "species": species, "box": box, "q6": q6}
    args[field] = change(args[field])
    for writer in (io.write_extxyz, io.write_lammps_dump):
        with pytest.raises(ValueError, match=message):
            writer(tmp_path / "x", **args)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="format: must be one of extxyz, lammps-dump"):
        io.write_configuration(tmp_path / "x", lattices.cscl(), "pdb")
