"""`python -m granjam.analyze` on .npz and LAMMPS dump files."""

import json

import numpy as np
import pytest

from granjam import analyze
from granjam.analysis import lattices, order


def write_dump(path, lat, shift=-1.0, scaled=False):
    rng = np.random.default_rng(0)
    with open(path, "w") as f:
        f.write("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n1\nITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n0 1\n"
                "ITEM: ATOMS id type radius x y z\n1 1 1.0 0 0 0\n")  # an earlier frame, ignored
        f.write(f"ITEM: TIMESTEP\n100\nITEM: NUMBER OF ATOMS\n{lat.n}\nITEM: BOX BOUNDS pp pp pp\n")
        for _ in range(3):
            f.write(f"{shift} {lat.box + shift}\n")
        f.write("ITEM: ATOMS id type radius " + ("xs ys zs" if scaled else "x y z") + "\n")
        for k in rng.permutation(lat.n):
            p = lat.pos[k] / lat.box if scaled else lat.pos[k] + shift
            f.write(f"{k + 1} {int(lat.species[k]) + 1} {float(lat.radius[k])!r} "
                    + " ".join(repr(float(v)) for v in p) + "\n")


def check_cscl(result, lat):
    assert result["n"] == lat.n
    assert result["n_contacts"] == 27 * 3 + 27 * 8
    assert result["z"] == pytest.approx(2 * 297 / 54)
    assert result["n_large"] == pytest.approx(0.5) and result["n_small"] == pytest.approx(0.5)
    assert result["rattlers"] == 0
    assert set(result["q_tilde"]) == {"all", "LL", "SS", "LS", "SL"}
    for config in result["q_tilde"].values():
        assert set(config) == {"3", "4", "6", "8"}
    assert result["q_tilde"]["SL"]["8"] == pytest.approx(0.5 * order.PERFECT_BCC8_Q8, rel=1e-9)
    assert result["q_tilde"]["LL"]["6"] == pytest.approx(0.5 * order.PERFECT_SC_Q6, rel=1e-9)
    assert result["mean_q6"]["S"] == pytest.approx(order.PERFECT_BCC8_Q6, rel=1e-9)


def test_npz_json(tmp_path, capsys):
    lat = lattices.cscl()
    path = tmp_path / "cscl.npz"
    np.savez(path, pos=lat.pos + 3 * lat.box, radius=lat.radius, box=lat.box)  # no species: from radius
    assert analyze.main([str(path), "--json"]) == 0
    check_cscl(json.loads(capsys.readouterr().out), lat)


@pytest.mark.parametrize("scaled", [False, True])
def test_lammps_dump_json_and_table(tmp_path, capsys, scaled):
    lat = lattices.cscl()
    path = tmp_path / "cscl.dump"
    write_dump(path, lat, scaled=scaled)
    assert analyze.main([str(path), "--json"]) == 0
    check_cscl(json.loads(capsys.readouterr().out), lat)
    assert analyze.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "Q~_l" in text and "SL" in text and "z = 11.0000" in text


def test_bad_input_names_the_problem(tmp_path, capsys):
    path = tmp_path / "bad.npz"
    np.savez(path, pos=np.zeros((2, 3)), box=10.0)
    assert analyze.main([str(path)]) == 2
    assert "radius" in capsys.readouterr().err


def _valid_npz(path):
    lat = lattices.cscl()
    np.savez(path, pos=lat.pos, radius=lat.radius, box=lat.box)
    return path


@pytest.mark.parametrize("case", ["empty", "truncated", "garbage", "n0", "shape"])
def test_bad_npz_is_refused_with_exit_2_naming_the_file(tmp_path, capsys, case):
    path = tmp_path / "bad.npz"
    if case == "empty":
        path.write_bytes(b"")
    elif case == "truncated":
        whole = _valid_npz(tmp_path / "whole.npz").read_bytes()
        path.write_bytes(whole[: len(whole) // 2])
    elif case == "garbage":
        path.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    elif case == "n0":
        np.savez(path, pos=np.zeros((0, 3)), radius=np.zeros(0), box=10.0)
    else:
        np.savez(path, pos=np.zeros((4, 3)), radius=np.ones(5), box=10.0)
    assert analyze.main([str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: ") and err.count("\n") == 1
    expected = {"empty": "not a readable .npz", "truncated": "not a readable .npz", "garbage": "not a readable .npz",
                "n0": "N >= 1", "shape": "pos: need shape (5, 3)"}[case]
    assert expected in err


def _dump_text(n_declared, rows, cut=None):
    text = (f"ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{n_declared}\nITEM: BOX BOUNDS pp pp pp\n0 4\n0 4\n0 4\n"
            "ITEM: ATOMS id type radius x y z\n")
    text += "".join(f"{k + 1} 1 0.5 {k % 4 + 0.5} {k // 4 % 4 + 0.5} {k // 16 + 0.5}\n" for k in range(rows))
    return text if cut is None else text[:cut]


@pytest.mark.parametrize("case,expected", [
    ("more_atoms_than_rows", "NUMBER OF ATOMS is 20 but the ATOMS section has only 16 row(s)"),
    ("cut_mid_row", "has 4 value(s), need 6"),
    ("cut_in_header", "ends inside BOX BOUNDS"),
    ("n0", "NUMBER OF ATOMS is 0"),
])
def test_bad_lammps_dump_is_refused_with_exit_2(tmp_path, case, expected):
    path = tmp_path / "bad.dump"
    whole = _dump_text(16, 16)
    text = {"more_atoms_than_rows": _dump_text(20, 16), "cut_mid_row": whole[: whole.rindex(" ", 0, len(whole) - 6)],
            "cut_in_header": whole[: whole.index("0 4\n0 4") + 4], "n0": _dump_text(0, 0)}[case]
    path.write_text(text)
    import subprocess
    import sys

    cli = subprocess.run([sys.executable, "-m", "granjam.analyze", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert cli.returncode == 2, cli.stderr
    assert "Traceback" not in cli.stderr and cli.stderr.count("\n") == 1
    assert expected in cli.stderr and str(path) in cli.stderr
    # the whole dump is fine
    path.write_text(whole)
    assert analyze.main([str(path), "--json"]) == 0
