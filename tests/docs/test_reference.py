"""The generated reference pages (docs/gen_reference.py): committed pages equal what the code gives,
every field and key is documented, and the documented accepted values are the ones enforced."""

import argparse
import dataclasses
import importlib.util
import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_reference", ROOT / "docs" / "gen_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("gen_reference", module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def generator():
    return _generator()


@pytest.fixture(scope="module")
def pages(generator):
    """{file name: text} as the code gives it now (rendered once for the module)."""
    return generator.render()


def test_committed_pages_equal_the_generated_ones(generator, pages):
    stale = [name for name, page in pages.items() if (generator.REFERENCE / name).read_text() != page]
    assert not stale, f"run `python docs/gen_reference.py`: {stale} differ from what the code gives"


def test_check_exits_1_on_a_stale_page_and_writes_nothing(generator, pages, tmp_path, monkeypatch, capsys):
    for name, page in pages.items():
        (tmp_path / name).write_text(page)
    monkeypatch.setattr(generator, "REFERENCE", tmp_path)
    monkeypatch.setattr(generator, "render", lambda: pages)
    assert generator.main(["--check"]) == 0
    stale = tmp_path / "cli.md"
    stale.write_text(pages["cli.md"].replace("## Exit codes", "## Exit code"))
    assert generator.main(["--check"]) == 1
    assert "docs/reference/cli.md" in capsys.readouterr().err
    assert stale.read_text() != pages["cli.md"]  # --check never writes
    assert generator.main([]) == 0
    assert stale.read_text() == pages["cli.md"]


def _table_keys(page: str, heading: str) -> list[str]:
    """The first-column names (`name`) of the table under the Markdown heading `heading`."""
    section = page.split(f"\n{heading}\n", 1)[1]
    section = re.split(r"\n#{2,3} ", section, maxsplit=1)[0]
    return re.findall(r"^\| `([^`]+)` \|", section, re.M)


def test_every_run_field_and_spec_key_is_in_spec_fields(pages):
    from granjam.params import FIELD_INFO, RunParams
    from sweeps import spec

    page = pages["spec-fields.md"]
    names = [f.name for f in dataclasses.fields(RunParams)]
    assert set(FIELD_INFO) == set(names), "granjam.params.FIELD_INFO must describe exactly the RunParams fields"
    run = _table_keys(page, "## [run]")
    assert run == [n for n in names if n not in spec.GRID_FIELDS]
    assert _table_keys(page, "## Grid fields of a run") == list(spec.GRID_FIELDS)
    assert set(spec.SWEEP_INFO) == set(spec.SWEEP_KEYS)
    assert _table_keys(page, "## [sweep]") == list(spec.SWEEP_KEYS)
    assert _table_keys(page, "## [grid]") == list(spec.GRID_INFO)
    assert _table_keys(page, "### [grid] x_s_refine") == list(spec.REFINE_INFO)
    if "limits" in spec.SWEEP_KEYS:
        assert _table_keys(page, "### [sweep] limits") == [f.name for f in dataclasses.fields(spec.SpecLimits)]
    for name in names:  # each run field's row states its accepted values
        row = re.search(rf"^\| `{name}` \|.*$", page, re.M).group(0)
        assert FIELD_INFO[name].meaning.split(" ")[0] in row


def test_the_documented_tables_are_the_keys_the_parser_accepts():
    from sweeps.spec import GRID_INFO, REFINE_INFO, SWEEP_KEYS, SpecError, parse_spec

    grid = '[grid]\ndelta = [0.5]\nx_s = [0.1, 0.2]\n'
    with pytest.raises(SpecError) as err:
        parse_spec('[sweep]\nbogus = 1\n' + grid)
    assert re.search(r"allowed: (.*)\)", str(err.value)).group(1).split(", ") == sorted(SWEEP_KEYS)
    with pytest.raises(SpecError) as err:
        parse_spec(grid + "bogus = 1\n")
    assert re.search(r"allowed: (.*)\)", str(err.value)).group(1).split(", ") == list(GRID_INFO)
    with pytest.raises(SpecError) as err:
        parse_spec(grid + "x_s_refine = {bogus = 1}\n")
    assert re.search(r"allowed: (.*)\)", str(err.value)).group(1).split(", ") == list(REFINE_INFO)
    spec = parse_spec('[grid]\ndelta = [0.5]\nx_s = [0.1]\n')  # a left-out key takes its documented default
    from sweeps.spec import GRID_DEFAULTS, SWEEP_DEFAULTS

    assert len(spec.seeds) == GRID_DEFAULTS["seeds"]
    assert {k: getattr(spec, k) for k in SWEEP_DEFAULTS} == SWEEP_DEFAULTS


def _outside(value_range, integer: bool) -> list:
    """Values just outside each bound of a ValueRange."""
    step = 1 if integer else 1e-9
    out = []
    if value_range.low is not None:
        out.append(value_range.low if value_range.low_open else value_range.low - step)
    if value_range.high is not None:
        out.append(value_range.high if value_range.high_open else value_range.high + step)
    return out


def _fields_with(attribute):
    from granjam.params import FIELD_INFO

    return [name for name, info in FIELD_INFO.items() if getattr(info, attribute)]


@pytest.mark.parametrize("name", _fields_with("range"))
def test_a_value_outside_the_documented_range_is_refused_naming_the_field(name):
    from granjam.params import FIELD_INFO, ParameterError, RunParams

    integer = next(f for f in dataclasses.fields(RunParams) if f.name == name).type == "int"
    values = _outside(FIELD_INFO[name].range, integer)
    assert values
    for value in values:
        with pytest.raises(ParameterError) as err:
            RunParams(**{name: int(value) if integer else value})
        assert err.value.field == name, f"{name} = {value}: refused for {err.value.field}, not {name}"
        assert str(FIELD_INFO[name].range) in str(err.value) or name == "n"


@pytest.mark.parametrize("name", [n for n in _fields_with("range") if n not in _fields_with("constraint")])
def test_a_closed_bound_of_the_documented_range_is_accepted(name):
    from granjam.params import FIELD_INFO, RunParams

    value_range = FIELD_INFO[name].range
    bounds = [b for b, is_open in ((value_range.low, value_range.low_open), (value_range.high, value_range.high_open))
              if b is not None and not is_open]
    for bound in bounds:
        assert getattr(RunParams(**{name: bound}), name) == bound


@pytest.mark.parametrize("name", _fields_with("choices"))
def test_exactly_the_documented_choices_are_accepted(name):
    from granjam.params import FIELD_INFO, ParameterError, RunParams

    for choice in FIELD_INFO[name].choices:
        assert getattr(RunParams(**{name: choice}), name) == choice
    with pytest.raises(ParameterError) as err:
        RunParams(**{name: "not-" + FIELD_INFO[name].choices[0]})
    assert err.value.field == name and FIELD_INFO[name].valid in str(err.value)


def test_value_range_states_and_tests_its_bounds():
    from granjam.params import ValueRange

    half_open = ValueRange(0.0, 1.0, low_open=True)
    assert str(half_open) == "in (0, 1]" and 1.0 in half_open and 0.0 not in half_open and 1.5 not in half_open
    assert str(ValueRange(0.0, low_open=True)) == "> 0" and 1e-300 in ValueRange(0.0, low_open=True)
    assert str(ValueRange(high=1.0, high_open=True)) == "< 1" and 1.0 not in ValueRange(high=1.0, high_open=True)
    assert -math.inf in ValueRange() and str(ValueRange()) == "any"


def test_every_store_variable_the_protocol_writes_is_in_the_schema(pages):
    from granjam.protocol import SERIES_VARS
    from sweeps import attributes, store

    page = pages["store-schema.md"]
    assert _table_keys(page, "## Series") == list(SERIES_VARS)
    assert _table_keys(page, "## Coordinates") == list(store.SERIES_DIMS)
    assert set(_table_keys(page, "## Per-run coordinates")) >= set(store.RUN_FIELDS) | {"run_id", "status"}
    assert set(_table_keys(page, "## Per-run coordinates")) == set(attributes.RUN_COORDINATES)
    assert _table_keys(page, "## `runs/<run_id>/configurations`") == list(attributes.CONFIGURATIONS)
    assert _table_keys(page, "## `runs/<run_id>/fine`") == list(attributes.FINE)


def test_every_command_and_exit_code_is_in_the_command_reference(pages):
    from granjam.cli import COMMANDS, EXIT_CODES

    page = pages["cli.md"]
    for command in COMMANDS:
        section = page.split(f"\n## python -m {command.name}\n", 1)[1].split("\n## ", 1)[0]
        assert f"usage: python -m {command.name}" in section
        for action in command.build_parser()._actions:
            if action.help != argparse.SUPPRESS:
                names = action.option_strings or [action.metavar or action.dest]
                assert any(f"`{name}" in section for name in names), f"{command.name}: {names} not in its section"
        stated = re.search(r"^Exit codes: (.*)\.$", section, re.M).group(1)
        assert [int(c) for c in re.findall(r"`(\d+)`", stated)] == list(command.exit_codes)
    assert _table_keys(page, "## Exit codes") == [str(code) for code in EXIT_CODES]


def test_api_page_names_importable_objects(generator, pages):
    import importlib

    for _, objects in generator.API:
        for name in objects:
            module, _, attribute = name.rpartition(".")
            assert hasattr(importlib.import_module(module), attribute), name
            assert f"::: {name}\n" in pages["api.md"]


def test_reduction_variables_carry_their_own_table_attributes(generator, tmp_path):
    from sweeps.attributes import reduction_attrs

    _, _, jam, q = generator.skeleton(tmp_path)
    for ds in (jam, q):
        for name in ds.variables:
            table = reduction_attrs(str(name))
            assert table, f"{name}: not in sweeps.attributes"
            assert ds[name].attrs["long_name"] == table["long_name"], f"{name} carries another variable's attributes"
            assert ds[name].attrs["units"] == table["units"], name
