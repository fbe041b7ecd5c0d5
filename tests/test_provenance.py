"""granjam.provenance.code_version: package version + git commit + dirty flag, from a temporary clone."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from granjam import __version__

ROOT = Path(__file__).resolve().parents[1]
GIT = ["git", "-c", "user.name=granjam-test", "-c", "user.email=test@example.invalid", "-c", "commit.gpgsign=false"]

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _version(tree: Path) -> str:
    """code_version() as a fresh interpreter importing granjam from `tree` reports it."""
    out = subprocess.run([sys.executable, "-c", "from granjam.provenance import code_version; print(code_version())"],
                         env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tree), "HOME": str(tree)}, cwd=tree,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def _git(tree: Path, *args: str) -> str:
    return subprocess.run([*GIT, "-C", str(tree), *args], check=True, capture_output=True, text=True).stdout.strip()


def test_code_version_follows_commits_and_the_dirty_flag_in_a_clone(tmp_path):
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)], check=True, timeout=120)
    # the clone holds the committed tree; put this checkout's package over it and commit that
    shutil.rmtree(clone / "granjam")
    shutil.copytree(ROOT / "granjam", clone / "granjam", ignore=shutil.ignore_patterns("__pycache__"))
    _git(clone, "add", "-A", "granjam")
    if _git(clone, "status", "--porcelain", "--untracked-files=no"):
        _git(clone, "commit", "--quiet", "-m", "this checkout's package")
    first = _git(clone, "rev-parse", "--short=12", "HEAD")
    assert _version(clone) == f"{__version__}+g{first}"

    readme = clone / "README.md"
    readme.write_text(readme.read_text() + "\nan edit\n")
    assert _version(clone) == f"{__version__}+g{first}.dirty"  # a tracked file differs from the commit

    _git(clone, "commit", "--quiet", "-am", "an edit")
    second = _git(clone, "rev-parse", "--short=12", "HEAD")
    assert second != first and _version(clone) == f"{__version__}+g{second}"

    (clone / "untracked.txt").write_text("not part of the code")
    assert _version(clone) == f"{__version__}+g{second}"  # untracked files do not make it dirty


def test_code_version_outside_a_checkout_is_the_distribution_version(tmp_path):
    plain = tmp_path / "plain"
    shutil.copytree(ROOT / "granjam", plain / "granjam", ignore=shutil.ignore_patterns("__pycache__"))
    version = _version(plain)
    assert version.split("+")[0] == __version__ and "dirty" not in version
