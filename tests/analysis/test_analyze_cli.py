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
