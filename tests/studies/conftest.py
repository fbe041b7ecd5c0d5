"""The small faulty store of the sweeps tests (tests/sweeps/conftest.py), shared with the study tests."""

import importlib.util
import shutil
from pathlib import Path

import pytest


def _sweeps_conftest():
    # loaded under its own name: a second module called "conftest" would shadow this one
    path = Path(__file__).resolve().parents[1] / "sweeps" / "conftest.py"
    module_spec = importlib.util.spec_from_file_location("tests_sweeps_conftest", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


_SWEEPS = _sweeps_conftest()
faulty_store = _SWEEPS.faulty_store


@pytest.fixture(scope="session")
def faulty_spec() -> str:
    """The TOML text of the faulty store's spec."""
    return _SWEEPS.FAULTY_SPEC



@pytest.fixture
def copy_specs(tmp_path, monkeypatch):
    """copy_specs(study): a copy of a study module's spec folder as its SPECS (main() sets the
    module's SPECS; monkeypatch restores it)."""
    def copy(study):
        folder = tmp_path / "specs"
        shutil.copytree(study.SPECS, folder)
        monkeypatch.setattr(study, "SPECS", folder)
        return folder

    return copy
