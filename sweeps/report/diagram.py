"""Report sections of the jamming-diagram tools: runs whose range does not bracket their
transitions (status records' "bracket", sweeps/tasks.py) and the X_S refinement points
(STORE/refinement.json, sweeps/refine.py)."""

from __future__ import annotations

from sweeps.report.tables import md_table


def cell_notes(records: dict, refinement: dict | None) -> dict:
    """{(delta, x_s): [note, ...]}: 'refined (x_star, level 1)', 'range does not bracket (k/n runs)'."""
    notes: dict = {}
    for p in (refinement or {}).get("added", []):
        notes.setdefault((float(p["delta"]), float(p["x_s"])), []).append(
            f"refined ({p['feature']}, level {p['level']})")
    counts: dict = {}
    for r in records.values():
        if r.get("status") != "done":
            continue
        key = (float(r["delta"]), float(r["x_s"]))
        bad, total = counts.get(key, (0, 0))
        counts[key] = (bad + int((r.get("bracket") or {}).get("brackets") is False), total + 1)
    for key, (bad, total) in counts.items():
        if bad:
            notes.setdefault(key, []).append(f"range does not bracket ({bad}/{total} runs)")
    return notes


def bracket_section(records: dict) -> str:
    """Markdown: the done runs whose unloading branch does not start jammed and end unjammed."""
    done = [r for r in records.values() if r.get("status") == "done"]
    unchecked = [r for r in done if (r.get("bracket") or {}).get("brackets") is None]
    bad = [r for r in done if (r.get("bracket") or {}).get("brackets") is False]
    text = ["Range check (`granjam.analysis.jamming.bracket_check`): a run's unloading branch should start jammed "
            "(≥ 50 % of each species in contact at φ_max) and end unjammed (≤ 10 % at φ_0); where it does not, its φ_J "
            "may lie outside the range and 'not found' means 'not bracketed'.", ""]
    if bad:
        rows = [[r["run_id"], f"{r['delta']:g}", f"{r['x_s']:g}", str(r["seed"]),
                 f"{r['params']['phi_0']:g}-{r['params']['phi_max']:g}", r["bracket"]["reason"]] for r in bad]
        text += [f"{len(bad)} of {len(done)} done runs do not bracket their transitions:", "",
                 md_table(["run id", "δ", "X_S", "seed", "φ range", "why"], rows)]
    else:
        text += [f"All {len(done) - len(unchecked)} checked done runs bracket their transitions."]
    if unchecked:
        text += ["", f"{len(unchecked)} done run(s) were not checked (written before the check existed, "
                 "or no n_L / n_S)."]
    return "\n".join(text)


def refinement_section(refinement: dict | None) -> str:
    """Markdown: the X_S points added by [grid] x_s_refine, or '' without refinement."""
    if not refinement:
        return ""
    added = refinement.get("added", [])
    state = "complete" if refinement.get("complete") else "not complete"
    text = [f"[grid] x_s_refine: levels = {refinement.get('levels')}, max_runs = {refinement.get('max_runs')}; "
            f"{len(added)} X_S point(s) added; {state}"
            + (f" ({refinement['note']})" if refinement.get("note") else "") + ".",
            "Each added point bisects the interval in which the two-transition region of its δ ends (x_star: X*_S) or "
            "starts (x_s_end: X°_S); it is marked 'refined' in the jamming table.", ""]
    if added:
        rows = [[f"{p['delta']:g}", f"{p['x_s']:g}", p["feature"], str(p["level"]),
                 f"{p['interval'][0]:g}–{p['interval'][1]:g}",
                 ", ".join(f"{k} = {v:g}" for k, v in p.get("overrides", {}).items()) or "—"]
                for p in sorted(added, key=lambda p: (p["delta"], p["x_s"]))]
        text.append(md_table(["δ", "X_S", "feature", "level", "bisected interval", "overrides"], rows))
    return "\n".join(text)
