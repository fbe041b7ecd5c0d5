"""The commands as a user runs them (granjam/cli.py): --version, the package listings, --help without work."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from granjam.cli import BAD_INPUT, COMMANDS, EXIT_CODES, command_list, exit_codes_of, summary
from granjam.provenance import code_version, git_describe

ROOT = Path(__file__).resolve().parents[2]


def run(*args, env=None, timeout=300):
    """python -m ARGS in the repository, with the test's environment (the repository importable)."""
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
                   **(env or {})}
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=environment, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("command", COMMANDS, ids=[c.name for c in COMMANDS])
def test_version_names_the_command_and_the_commit(command):
    done = run(command.name, "--version")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"python -m {command.name} (granjam {code_version()})"
    described = git_describe()
    if described is not None:  # a git checkout: the version carries its commit
        assert f"+g{described[0]}" in done.stdout


@pytest.mark.parametrize("package", sorted({c.package for c in COMMANDS} - {"cluster"}))
def test_python_m_package_lists_every_command_with_its_summary(package):
    done = run(package)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    commands = [c for c in COMMANDS if c.package == package]
    assert commands
    for command in commands:
        line = next((ln for ln in lines if ln.split() and ln.split()[:3] == ["python", "-m", command.name]), None)
        assert line is not None, f"python -m {package} does not list {command.name}:\n{done.stdout}"
        assert line.endswith(summary(command.build_parser().description))
    assert done.stdout.strip() == command_list(package)


def test_warmup_help_shows_the_description_without_loading_the_engine(tmp_path):
    probe = textwrap.dedent("""
        import runpy, sys
        sys.argv = ["cluster.warmup", "--help"]
        try:
            runpy.run_module("cluster.warmup", run_name="__main__")
        except SystemExit as stop:
            code = stop.code
        loaded = sorted(m for m in sys.modules if m.startswith(("granjam.engine", "granjam.protocol", "numba")))
        print("EXIT", code, "LOADED", loaded)
    """)
    environment = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=environment, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert "EXIT 0 LOADED []" in done.stdout
    description = " ".join(next(c for c in COMMANDS if c.name == "cluster.warmup").build_parser().description.split())
    assert " ".join(done.stdout.split("EXIT")[0].split()).find(description[:60]) >= 0
    assert not (tmp_path / "cache").exists()  # nothing compiled, nothing cached


def test_every_exit_code_a_command_returns_has_a_meaning():
    for command in COMMANDS:
        assert set(command.exit_codes) <= set(EXIT_CODES), command.name
        assert BAD_INPUT in command.exit_codes and 0 in command.exit_codes


def test_exit_codes_of_follows_main_into_the_functions_it_returns(tmp_path, monkeypatch):
    (tmp_path / "fake_command.py").write_text(textwrap.dedent("""
        import sys
        from granjam.cli import STORE_CONFLICT

        class Refused(Exception):
            exit_code = 5

        def helper():
            return 7  # never returned by main: not an exit code

        def _main(args):
            if args:
                return STORE_CONFLICT
            try:
                pass
            except Refused as err:
                return err.exit_code
            return 0 if args is None else 1

        def main(argv=None):
            if argv == ["stop"]:
                sys.exit(130)
            helper()
            return _main(argv)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    assert exit_codes_of("fake_command") == (0, 1, 2, 3, 5, 130)


def test_summary_is_the_first_sentence_of_the_first_line():
    assert summary("Run a sweep: one task per run. Exit codes: 0 done.") == "Run a sweep: one task per run."
    assert summary("One line without a full stop\nsecond line. more") == "One line without a full stop"
    assert summary("Version 0.1.0 ships. Then") == "Version 0.1.0 ships."
    assert summary("") == ""
