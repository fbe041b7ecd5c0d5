"""`python -m sweeps.export`: kept configurations of a real store to extended XYZ (read by ASE) and LAMMPS dumps."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from storage_faults import in_private_mounts, private_mounts_work, subprocess_env

import sweeps
from granjam import analyze
from granjam.io import SPECIES_SYMBOLS
from granjam.params import particle_counts
from sweeps.export import export_configuration, main

ase_io = pytest.importorskip("ase.io")
ROOT = Path(__file__).resolve().parents[2]


def test_ase_reads_the_stored_configuration(faulty_store, tmp_path):
    path, _ = faulty_store
    top = next(c for c in sweeps.load_configurations(path, 0.73, 0.1, 0) if c.label == "phi_max")
    out = export_configuration(path, 0.73, 0.1, 0, tmp_path / "top.extxyz", "extxyz")
    atoms = ase_io.read(out, format="extxyz")
    np.testing.assert_array_equal(atoms.get_positions(), top.pos)
    np.testing.assert_array_equal(atoms.arrays["radius"], top.radius)
    np.testing.assert_array_equal(atoms.arrays["q6"], top.q6)
    np.testing.assert_array_equal(np.array(atoms.get_chemical_symbols()), np.array(SPECIES_SYMBOLS)[top.species])
    np.testing.assert_array_equal(atoms.cell.array, np.diag([top.box] * 3))
    assert atoms.pbc.all() and (top.species == 1).sum() == particle_counts(200, 0.73, 0.1)[1]
    assert atoms.info["label"] == "phi_max" and atoms.info["delta"] == 0.73 and atoms.info["seed"] == 0
    assert atoms.info["run_id"] == sweeps.find_run_id(path, 0.73, 0.1, 0) and atoms.info["phi"] == top.phi


def test_analyze_on_the_exported_dump_equals_analyze_on_the_npz(faulty_store, tmp_path):
    path, _ = faulty_store
    kept = sweeps.load_configurations(path, 0.73, 0.3, 2)
    jump = next(c for c in kept if c.label == "jump_L")
    np.savez(tmp_path / "jump.npz", pos=jump.pos, radius=jump.radius, species=jump.species, box=jump.box)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cli = subprocess.run(
        [
            sys.executable,
            "-m",
            "sweeps.export",
            str(path),
            "--delta",
            "0.73",
            "--x-s",
            "0.3",
            "--seed",
            "2",
            "--phi",
            f"{jump.phi:.6f}",
            "--format",
            "lammps-dump",
            "--out",
            str(tmp_path / "jump.dump"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert cli.returncode == 0, cli.stderr
    assert cli.stdout.strip().splitlines()[-1].startswith("wrote ")
    from_npz = analyze.analyze_packing(analyze.load_packing(tmp_path / "jump.npz"))
    dumped = analyze.load_packing(tmp_path / "jump.dump")
    np.testing.assert_allclose(dumped.pos, jump.pos, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(dumped.species, jump.species)
    from_dump = analyze.analyze_packing(dumped)
    assert from_npz["n_contacts"] > 0
    for key in (
        "n_contacts",
        "z",
        "n_large",
        "n_small",
        "n_large_nr",
        "n_small_nr",
        "rattlers",
        "contacts",
        "phi",
        "box",
    ):
        assert from_dump[key] == pytest.approx(from_npz[key], rel=0, abs=1e-12), key
    for config, values in from_npz["q_tilde"].items():
        for ell, value in values.items():
            assert from_dump["q_tilde"][config][ell] == pytest.approx(value, rel=0, abs=1e-12)


def test_bad_selections_name_what_exists(faulty_store, tmp_path, capsys):
    path, _ = faulty_store
    args = [str(path), "--x-s", "0.1", "--seed", "0", "--out", str(tmp_path / "x.extxyz")]

    def refused(*extra):
        assert main([*args[:1], *extra, *args[1:]] if "--delta" in extra else [*args, *extra]) == 2
        return capsys.readouterr().err

    err = refused("--delta", "0.5")
    assert (
        "no run at delta=0.5" in err
        and "delta in {0.73}" in err
        and "x_s in {0.1, 0.3}" in err
        and "seed in {0, 1, 2}" in err
    )
    assert "is failed, not done" in main_err(path, tmp_path, capsys, seed="1")
    err = refused("--delta", "0.73", "--label", "jump_X")
    assert "no configuration labelled 'jump_X'" in err and "phi_max" in err and "jump_L" in err and "coarse" in err
    err = refused("--delta", "0.73", "--phi", "0.6123")
    assert "no configuration kept at phi = 0.6123" in err and "phi_max @ 0.7000" in err
    err = refused("--delta", "0.73", "--label", "coarse")
    assert "label 'coarse' is kept at" in err and "choose one with --phi" in err
    assert main([str(tmp_path / "nothing.zarr"), "--delta", "0.73", "--x-s", "0.1", "--seed", "0", "--out", "x"]) == 2
    assert "not a granjam sweep store" in capsys.readouterr().err
    assert not (tmp_path / "x.extxyz").exists()


def main_err(path, tmp_path, capsys, seed):
    assert main([str(path), "--delta", "0.73", "--x-s", "0.1", "--seed", seed, "--out", str(tmp_path / "y")]) == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("case", ["missing", "under_file", "a_folder"])
def test_an_out_in_a_missing_folder_is_refused_and_no_folder_is_made(faulty_store, tmp_path, capsys, case):
    path, _ = faulty_store
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    out, expected = {
        "missing": (tmp_path / "missing" / "dir" / "x.extxyz",
                    f"error: --out: the folder {tmp_path / 'missing' / 'dir'} does not exist; create it first or name "
                    "another --out"),
        "under_file": (tmp_path / "afile" / "x.extxyz",
                       f"error: --out: the folder {tmp_path / 'afile'} is not a folder; "),
        "a_folder": (tmp_path / "adir", f"error: --out: {tmp_path / 'adir'} is a folder; name the file to write"),
    }[case]
    before = sorted(tmp_path.rglob("*"))
    assert main([str(path), "--delta", "0.73", "--x-s", "0.1", "--seed", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(expected)
    assert sorted(tmp_path.rglob("*")) == before


def test_a_refused_export_write_is_exit_5_and_leaves_no_file(faulty_store, tmp_path):
    """The write refused with ENOSPC (storage_faults wraps granjam.io's writer): one line naming --out, no file."""
    path, _ = faulty_store
    out = tmp_path / "x.extxyz"
    cli = subprocess.run([sys.executable, "-m", "storage_faults", "granjam.io:_write", "ENOSPC", "sweeps.export",
                          str(path), "--delta", "0.73", "--x-s", "0.1", "--seed", "0", "--out", str(out)],
                         env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert cli.returncode == 5, cli.stderr
    assert cli.stderr.strip() == (f"storage error: cannot write {out}: No space left on device (ENOSPC); "
                                  "nothing was written")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not private_mounts_work(), reason="needs unshare and mount (a tmpfs in a private mount namespace)")
def test_an_export_onto_a_full_disk_is_exit_5_and_leaves_no_half_file(faulty_store, tmp_path):
    """A real ENOSPC: --out on a 8 kB tmpfs (in a mount namespace of the test's own), too small for the file."""
    path, _ = faulty_store
    disk = tmp_path / "disk"
    disk.mkdir()
    script = (f"mount -t tmpfs -o size=8k tmpfs {disk} || exit 99\n"
              f"{sys.executable} -m sweeps.export {path} --delta 0.73 --x-s 0.1 --seed 0 --out {disk / 'x.extxyz'} "
              f"2> {tmp_path / 'err'}; echo $? > {tmp_path / 'rc'}; ls -A {disk} > {tmp_path / 'left'}")
    done = in_private_mounts(script, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "rc").read_text().strip() == "5", (tmp_path / "err").read_text()
    assert (tmp_path / "err").read_text().strip() == (f"storage error: cannot write {disk / 'x.extxyz'}: No space left "
                                                      "on device (ENOSPC); nothing was written")
    assert (tmp_path / "left").read_text() == ""
