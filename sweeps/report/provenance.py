"""Provenance of a report: compute cost of the done runs and the code versions that made them."""

from __future__ import annotations

import math

from sweeps.report.tables import md_table


def cpu_seconds(record: dict) -> tuple[float, bool]:
    """(CPU seconds of a run, whether they are its wall time): its cpu_s, or for a run recorded
    before cpu_s its wall_s (an upper bound: one thread uses at most its wall time)."""
    cpu = record.get("cpu_s")
    if cpu is None:
        return float(record.get("wall_s") or 0.0), True
    return float(cpu), False


def compute_cost(records: dict) -> dict:
    """Sums over the done runs' records: wall and CPU seconds, core-hours (CPU time), particle-steps
    and their rate per CPU second; wall_only: the done runs without cpu_s, counted at their wall time."""
    done = [r for r in records.values() if r.get("status") == "done"]
    wall = float(sum(r.get("wall_s") or 0.0 for r in done))
    timed = [cpu_seconds(r) for r in done]
    cpu = float(sum(c for c, _ in timed))
    steps = int(sum(r.get("particle_steps") or 0 for r in done))
    return {"runs": len(done), "wall_s": wall, "cpu_s": cpu, "core_hours": cpu / 3600.0,
            "wall_only": sum(1 for _, w in timed if w), "particle_steps": steps,
            "rate": steps / cpu if cpu > 0 else math.nan}


def versions_by_group(records: dict) -> dict[tuple[float, float], dict[str, int]]:
    """{(delta, x_s): {code_version: done runs}} over the done runs' records (granjam.provenance.code_version)."""
    groups: dict[tuple[float, float], dict[str, int]] = {}
    for r in records.values():
        if r.get("status") != "done":
            continue
        versions = groups.setdefault((float(r["delta"]), float(r["x_s"])), {})
        version = str(r.get("code_version") or "unknown")
        versions[version] = versions.get(version, 0) + 1
    return dict(sorted(groups.items()))


def versions_section(records: dict) -> str:
    """Markdown: one line when every done run has the same code_version, else a warning and a table per (delta, x_s)."""
    groups = versions_by_group(records)
    every = sorted({v for versions in groups.values() for v in versions})
    if not every:
        return "- runs: no done run"
    if len(every) == 1:
        return f"- runs: all {sum(sum(v.values()) for v in groups.values())} done runs by granjam {every[0]}"
    rows = [[f"{d:g}", f"{x:g}", ", ".join(f"{v} ({n})" for v, n in sorted(versions.items()))]
            for (d, x), versions in groups.items()]
    return "\n".join([f"- **the done runs span {len(every)} code versions** ({', '.join(every)}); "
                      "results made by different code are pooled in the tables below:", "",
                      md_table(["δ", "X_S", "code version (done runs)"], rows), ""])
