"""`python -m sweeps.report STORE STORE --out DIR`: one jamming diagram from stores of two protocols."""

import numpy as np
import pytest

import sweeps
from sweeps.report import main
from sweeps.report.combined import combined_diagram, join_stores, second_line_onset, store_jamming
from sweeps.run import run_sweep
from sweeps.store import StoreError

SPEC = """\
[sweep]
name = "{name}"

[grid]
delta = {delta}
x_s = {x_s}
seeds = 2

[run]
n = 400
phi_0 = 0.6
phi_max = 0.8
phi_step = 0.002
protocol = "{protocol}"
"""


def _store(tmp, name, delta, protocol, client, x_s="[0.05, 0.2, 0.4]", extra=""):
    path = tmp / f"{name}.zarr"
    spec = sweeps.parse_spec(SPEC.format(name=name, delta=delta, protocol=protocol, x_s=x_s) + extra, f"{name}.toml")
    # synthetic runner (tests/sweeps/synthetic_jamming.py): second line at 0.12 < X_S < 0.33 for delta < 0.6
    assert run_sweep(spec, store=path, client=client, runner="synthetic_jamming:run_protocol", progress=False).ok
    return path


@pytest.fixture(scope="module")
def stores(tmp_path_factory, dask_client):
    tmp = tmp_path_factory.mktemp("combined")
    return (_store(tmp, "low", "[0.3, 0.5]", "quasistatic_unload", dask_client),
            _store(tmp, "high", "[0.73]", "dynamic", dask_client),
                    _store(tmp, "overlap", "[0.5]", "dynamic", dask_client),
            _store(tmp, "high_x", "[0.3]", "dynamic", dask_client, x_s="[0.6]"))


def test_combined_diagram_joins_the_deltas_of_two_stores_with_their_protocols(stores, tmp_path):
    low, high, *_ = stores
    before = [(p / "zarr.json").read_bytes() for p in (low, high)]
    index = combined_diagram([low, high], tmp_path / "out")
    text = index.read_text()
    rows = {
        tuple(c.strip() for c in line.strip("|").split("|")[:4])
        for line in text.splitlines()
        if line.startswith("| 0.")
    }
    assert (("0.3", "0.2", str(low), "quasistatic_unload") in rows and ("0.73", "0.4", str(high), "dynamic") in rows)
    assert len([r for r in rows if len(r) == 4 and r[1] in ("0.05", "0.2", "0.4")]) == 9
    assert "it starts in (0.5, 0.73]" in text
    assert (tmp_path / "out" / "figures" / "fig06_phi_j_vs_x_s.png").stat().st_size > 0
    assert (tmp_path / "out" / "jamming_diagram.csv").read_text().count("\n") == 10  # header + 9 cells
    assert [(p / "zarr.json").read_bytes() for p in (low, high)] == before


def test_joined_cells_equal_each_stores_own_reduction(stores):
    low, high, *_ = stores
    parts = [(str(p), *store_jamming(p)) for p in (low, high)]
    joined, owner = join_stores(parts)
    for _, _, jam in parts:
        for name in ("phi_j_mean", "phi_j_2_mean", "two_fraction", "x_star", "x_s_end"):
            mine = joined[name].sel(delta=jam.delta.values)
            if "x_s" in jam[name].dims:
                mine = mine.sel(x_s=jam.x_s.values)
            np.testing.assert_array_equal(mine.values, jam[name].values.astype(float))
    onset = second_line_onset(joined)
    assert onset["with_second_line"] == [0.3, 0.5] and onset["without"] == [0.73]
    assert abs(float(joined.x_star.sel(delta=0.5)) - 0.33) < 0.2  # grid 0.2 / 0.4 only: interpolated
    assert owner[(0.73, 0.05)][1]["protocol"] == "dynamic"


def test_a_delta_in_two_stores_is_refused_with_its_name(stores, tmp_path, capsys):
    low, _, overlap, _ = stores
    with pytest.raises(StoreError, match=r"\(delta = 0.5, x_s = 0.05\) is in two stores"):
        combined_diagram([low, overlap], tmp_path / "out")
    assert main([str(low), str(overlap), "--out", str(tmp_path / "cli")]) == 2
    assert "(delta = 0.5, x_s = 0.05) is in two stores" in capsys.readouterr().err
    assert not (tmp_path / "cli" / "diagram.md").exists()


def test_cli_with_several_stores_needs_out(stores, tmp_path, capsys):
    low, high, *_ = stores
    assert main([str(low), str(high)]) == 2
    assert "--out" in capsys.readouterr().err
    assert main([str(low), str(high), "--out", str(tmp_path / "diagram")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out == [f"combined diagram of 2 sources (2 stores): {tmp_path / 'diagram' / 'diagram.md'}"]


@pytest.fixture(scope="module")
def protocol_stores(tmp_path_factory, dask_client):
    """delta = 0.3 at X_S = 0.6 with the low store's parameters; delta = 0.73 at two unloading rates."""
    tmp = tmp_path_factory.mktemp("protocols")
    return (_store(tmp, "high_x_same", "[0.3]", "quasistatic_unload", dask_client, x_s="[0.6]"),
            _store(tmp, "rate_3e-5", "[0.73]", "dynamic", dask_client, x_s="[0.05, 0.2]", extra="rate_unload = 3e-5\n"),
            _store(tmp, "rate_5e-5", "[0.73]", "dynamic", dask_client, x_s="[0.4, 0.6]", extra="rate_unload = 5e-5\n"))


def test_one_delta_from_two_stores_at_different_x_s(stores, protocol_stores, tmp_path):
    """delta = 0.3 takes X_S <= 0.4 from one store and X_S = 0.6 from another with the same run
    parameters: the meeting points are found on the joined cells."""
    low, *_ = stores
    high_x = protocol_stores[0]
    parts = [(str(p), *store_jamming(p)) for p in (low, high_x)]
    joined, owner = join_stores(parts)
    assert list(joined.x_s.values) == [0.05, 0.2, 0.4, 0.6]
    assert owner[(0.3, 0.6)][0] == str(high_x) and owner[(0.3, 0.2)][0] == str(low)
    assert int(joined.n_runs.sel(delta=0.5, x_s=0.6)) == 0 and np.isnan(
        float(joined.phi_j_mean.sel(delta=0.5, x_s=0.6))
    )
    assert float(joined.x_s_end.sel(delta=0.3)) == 0.2 and float(joined.x_star_grid.sel(delta=0.3)) == 0.4
    text = combined_diagram([low, high_x], tmp_path / "out").read_text()
    assert f"| 0.3 | 0.6 | {high_x} | quasistatic_unload |" in text
    assert "δ = 0.3 (X_S 0.05–0.4), δ = 0.5 (X_S 0.05–0.4)" in text


@pytest.mark.parametrize("case", ["protocol", "rate"])
def test_one_delta_under_two_sets_of_run_parameters_is_refused_naming_them(stores, protocol_stores, tmp_path, capsys,
                                                                          case):
    """A delta's line, X*_S and X°_S are one protocol's: delta = 0.3 from a quasi-static and a
    dynamic store, or delta = 0.73 unloaded at 3e-5 and at 5e-5, is refused (exit 2), nothing written."""
    low, _, _, dynamic_0_3 = stores
    _, slow, fast = protocol_stores
    sources, expected = {
        "protocol": ([low, dynamic_0_3], f"delta = 0.3: its cells come from stores with different run parameters "
                     f"(fire_force_tol: 0.0001 vs 1e-06, protocol: 'quasistatic_unload' vs 'dynamic'; {low} vs "
                     f"{dynamic_0_3}): X_S 0.05, 0.2, 0.4 from "
                     f"{low}; X_S 0.6 from {dynamic_0_3}; one line of the diagram is one protocol"),
        "rate": ([slow, fast], f"delta = 0.73: its cells come from stores with different run parameters "
                 f"(rate_unload: 3e-05 vs 5e-05; {slow} vs {fast}): X_S 0.05, 0.2 from {slow}; "
                 f"X_S 0.4, 0.6 from {fast}; "),
    }[case]
    before = [(p / "zarr.json").read_bytes() for p in sources]
    with pytest.raises(StoreError) as info:
        combined_diagram(sources, tmp_path / "out")
    assert str(info.value).startswith(expected)
    assert main([*map(str, sources), "--out", str(tmp_path / "cli")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {expected}") and "\n" not in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cli").exists()
    assert [(p / "zarr.json").read_bytes() for p in sources] == before


def test_each_stores_cell_notes_reach_the_combined_table(stores, tmp_path, dask_client):
    """A refined point of one store is marked in the combined table as in that store's own report."""
    from sweeps.refine import run_refined

    _, high, *_ = stores
    path = tmp_path / "refined.zarr"
    text = SPEC.format(name="refined", delta="[0.5]", protocol="quasistatic_unload", x_s="[0.05, 0.2, 0.4]")
    text = text.replace("seeds = 2\n", "seeds = 2\nx_s_refine = {levels = 1}\n")
    _, report = run_refined(sweeps.parse_spec(text, "refined.toml"), run_sweep, store=path, client=dask_client,
                            runner="synthetic_jamming:run_protocol", progress=False)
    assert report.ok
    diagram = combined_diagram([path, high], tmp_path / "out").read_text()
    row = next(line for line in diagram.splitlines() if line.startswith("| 0.5 | 0.3 |"))
    assert row.rstrip(" |").endswith("refined (x_star, level 1)")
    assert "| 0.73 | 0.2 |" in diagram and "refined" not in next(
        line for line in diagram.splitlines() if line.startswith("| 0.73 | 0.2 |"))


def _table_cells(text: str, label: str) -> list[str]:
    """The combined jamming table's rows with the source label taken out."""
    return [line.replace(label, "SOURCE") for line in text.splitlines() if line.startswith("| 0.")]


def test_a_committed_report_folder_stands_in_for_its_store(stores, tmp_path, dask_client, capsys):
    """Stores are never committed: the diagram drawn from one store's report folder
    (report.json + jamming.csv) and another store equals the one drawn from both stores,
    cell notes (a refined point) included, and reads the folder's run parameters."""
    from sweeps.refine import run_refined
    from sweeps.report import write_report

    _, high, *_ = stores
    path = tmp_path / "refined.zarr"
    text = SPEC.format(name="refined", delta="[0.5]", protocol="quasistatic_unload", x_s="[0.05, 0.2, 0.4]")
    text = text.replace("seeds = 2\n", "seeds = 2\nx_s_refine = {levels = 1}\n")
    assert run_refined(sweeps.parse_spec(text, "refined.toml"), run_sweep, store=path, client=dask_client,
                       runner="synthetic_jamming:run_protocol", progress=False)[1].ok
    folder = tmp_path / "refined-report"
    write_report(path, folder, sq_deltas=[], max_x_s=1)
    from_stores = combined_diagram([path, high], tmp_path / "from_stores")
    from_folder = combined_diagram([folder, high], tmp_path / "from_folder")
    assert _table_cells(from_folder.read_text(), str(folder)) == _table_cells(from_stores.read_text(), str(path))
    assert any("refined (x_star, level 1)" in line for line in _table_cells(from_folder.read_text(), str(folder)))
    assert f"{folder} (the report of `{path.name}`)" in from_folder.read_text()
    x_star = [
        line for line in from_folder.read_text().split("## X*_S and X°_S")[1].splitlines() if line.startswith("| 0.5")
    ]
    assert x_star == [
        line for line in from_stores.read_text().split("## X*_S and X°_S")[1].splitlines() if line.startswith("| 0.5")
    ]
    # the folder keeps standing in once its store is gone, and names it (not a path it once kept)
    import json
    import shutil

    shutil.rmtree(path)
    source = json.loads((folder / "report.json").read_text())
    (folder / "report.json").write_text(json.dumps({**source, "store": f"results/{path.name}"}))
    again = combined_diagram([folder, high], tmp_path / "again")
    assert _table_cells(again.read_text(), str(folder)) == _table_cells(from_folder.read_text(), str(folder))
    assert f"{folder} (the report of `{path.name}`)" in again.read_text()
    capsys.readouterr()
    assert main([str(folder), str(high), "--out", str(tmp_path / "cli")]) == 0
    assert capsys.readouterr().out.startswith("combined diagram of 2 sources (1 store, 1 report folder): ")


def test_a_folder_without_a_usable_jamming_table_is_refused(stores, tmp_path, capsys):
    _, high, *_ = stores
    folder = tmp_path / "broken-report"
    folder.mkdir()
    (folder / "report.json").write_text('{"run_params": {"n": 400}}')
    (folder / "jamming.csv").write_text("delta,x_s,n_runs,phi_j_mean\n0.3,0.05,2,not-a-number\n")
    assert main([str(folder), str(high), "--out", str(tmp_path / "out")]) == 2
    assert "not a readable report folder" in capsys.readouterr().err
