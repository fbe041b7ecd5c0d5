"""Which code made a result: `code_version()` (docs/design.md, "Packings, status and provenance").

The package version with the git commit of the source tree it is imported from, as a
PEP 440 local version: "0.1.0+g1a2b3c4" for a clean checkout, "0.1.0+g1a2b3c4.dirty"
when tracked files differ from that commit. Outside a git checkout of granjam (an
installed wheel), the installed distribution's metadata: its version, with the commit
recorded by pip for a VCS install ("0.1.0+g1a2b3c4"), else "0.1.0". Computed once per
process.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

from . import __version__

#: the package folder whose checkout is asked (granjam/)
PACKAGE_DIR = Path(__file__).resolve().parent


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_describe(package_dir: Path = PACKAGE_DIR) -> tuple[str, bool] | None:
    """(short commit, dirty) of the git checkout holding package_dir, or None when it is not in one."""
    top = _git(package_dir, "rev-parse", "--show-toplevel")
    if not top or not (Path(top) / "granjam" / "__init__.py").resolve() == package_dir / "__init__.py":
        return None  # not a checkout of granjam (e.g. site-packages inside some other repository)
    commit = _git(package_dir, "rev-parse", "--short=12", "HEAD")
    if not commit:
        return None
    status = _git(package_dir, "status", "--porcelain", "--untracked-files=no")
    return commit, bool(status)


def _distribution_version() -> str:
    from importlib import metadata

    try:
        dist = metadata.distribution("granjam")
    except metadata.PackageNotFoundError:
        return __version__
    version = dist.version
    try:
        commit = json.loads(dist.read_text("direct_url.json") or "{}").get("vcs_info", {}).get("commit_id")
    except (json.JSONDecodeError, AttributeError):
        commit = None
    return f"{version}+g{commit[:12]}" if commit and "+" not in version else version


@functools.cache
def code_version() -> str:
    """Return the version string every run, store and report records (module docstring)."""
    described = git_describe()
    if described is None:
        return _distribution_version()
    commit, dirty = described
    return f"{__version__}+g{commit}" + (".dirty" if dirty else "")


def add_version_argument(parser) -> None:
    """Give an argparse parser ``--version``, printing the program and ``code_version()``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The command's parser; its ``prog`` names the command in the printed line.
    """
    import argparse

    class _Version(argparse.Action):
        # the version is computed only when asked: code_version() runs git
        def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
            super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

        def __call__(self, parser, namespace, values, option_string=None):
            # stdout, as argparse's own "version" action prints (parser.exit's message goes to stderr)
            parser._print_message(f"{parser.prog} (granjam {code_version()})\n", sys.stdout)
            parser.exit()

    parser.add_argument("--version", action=_Version, help="print the granjam version with its git commit and exit")


__all__ = ["add_version_argument", "code_version", "git_describe"]
