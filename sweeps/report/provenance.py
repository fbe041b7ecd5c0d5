"""Provenance of a report: compute cost of the done runs and the code versions that made them."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path


def git_version() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return "no commit"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def compute_cost(records: dict) -> dict:
    done = [r for r in records.values() if r.get("status") == "done"]
    wall = float(sum(r.get("wall_s") or 0.0 for r in done))
    steps = int(sum(r.get("particle_steps") or 0 for r in done))
    return {"runs": len(done), "wall_s": wall, "core_hours": wall / 3600.0, "particle_steps": steps,
            "rate": steps / wall if wall > 0 else math.nan}
