"""Engine throughput against Verlet skin on the standard scenes: the table behind `default_skin`.

    python studies/calibration/skin_table.py [--n 6000] [--steps 2000] [--repeats 3] [--out studies/results/skin.json]
    python studies/calibration/skin_table.py --from-json studies/results/skin.json   # the table, no timing

For each scene of `granjam.bench.SCENES` (relaxed as `python -m granjam.bench` does) and
each skin of the grid, the engine is timed over STEPS steps at fixed box with the
protocol's model (`granjam.bench.protocol_model`) and only the skin changed; the skins
are timed in turn, one run each per round, REPEATS rounds, so that all skins of a scene
share the machine's load. Skins are ranked by a paired comparison: per round each
skin's rate relative to the mean of all skins in that round, median over rounds; the
first of each scene is the scene's row of the table. --out writes the measurements (the
record); the table (`derive_table`) goes to the package data file granjam/data/skin.json
(--data-out), which `granjam.params.SKIN_TABLE` reads, once every scene was measured.
--from-json FILE writes that file from an existing record without timing anything. Every
measurement records the 1-minute load average: on a shared machine compare skins within
one file, not absolute figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from granjam import calibration  # noqa: E402
from granjam.bench import SCENES, config_scene, make_scene, protocol_model, time_config  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
#: the package data file the table goes to (granjam.params.SKIN_TABLE reads it)
DATA_OUT = REPO_ROOT / "granjam" / "data" / "skin.json"
DESCRIPTION = ("Verlet skin (r_L) of each standard benchmark scene (granjam.bench.SCENES): rows [delta, x_s, skin], "
               "the skin of the highest median paired relative throughput (particle-steps/s) of the scene's "
               "skins; granjam.params.default_skin picks a row for any (delta, x_s)")

#: skins timed (r_L): scenes whose small radius is >= 0.5 / the others
SKINS_COARSE = (0.05, 0.075, 0.1, 0.15, 0.2)
SKINS_FINE = (0.02, 0.035, 0.05, 0.075, 0.1)

#: the skin the scenes are relaxed with (any skin gives the same packing up to round-off)
RELAX_SKIN = 0.1


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def measure_scene(name: str, n: int, steps: int, repeats: int, skins, config_dir: Path | None = None,
                  log=print) -> dict:
    """Particle-steps/s per skin on one relaxed scene, skins interleaved per round."""
    scene = SCENES[name]
    source = "relaxed here (granjam.bench.make_scene)"
    if config_dir is not None and (config_dir / f"{name}.npz").is_file():
        path = config_dir / f"{name}.npz"
        with np.load(path) as data:
            config = {key: data[key] for key in data.files}
        source = f"{path} (sha256 {hashlib.sha256(path.read_bytes()).hexdigest()})"
        n = int(config["radius"].shape[0])
    else:
        config = make_scene(scene, n, skin=RELAX_SKIN)
    if skins is None:
        skins = SKINS_COARSE if min(scene.delta, 1.0) >= 0.5 or scene.x_s == 0.0 else SKINS_FINE
    delta, x_s, n_large, n_small = config_scene(config)
    base = protocol_model(delta, x_s, n_large, n_small)
    runs = {skin: [] for skin in skins}
    for r in range(repeats):
        for skin in skins:
            runs[skin].append(time_config(config, steps, 1, dataclasses.replace(base, skin=skin)))
        log(f"  {name} round {r + 1}/{repeats}: " + ", ".join(
            f"{skin:g}: {runs[skin][-1]['particle_steps_per_s'] / 1e6:.2f}" for skin in skins) + " M particle-steps/s")
    rows = []
    for skin in skins:
        seconds = [t["wall_s"][0] for t in runs[skin]]
        rows.append({
            "skin": skin,
            "particle_steps_per_s": n * steps / statistics.median(seconds),
            "particle_steps_per_s_fastest": n * steps / min(seconds),
            "seconds": seconds,
            "rebuilds": [t["rebuilds"] for t in runs[skin]],
            "neighbors_per_particle": runs[skin][-1]["neighbors_per_particle"],
            "contacts_per_particle": runs[skin][-1]["contacts_per_particle"],
            "load_average_1min": [t["load_average_1min"] for t in runs[skin]],
        })
    best = rank_skins(rows, repeats)
    return {"scene": name, "delta": scene.delta, "x_s": scene.x_s, "phi": scene.phi, "n": n, "steps": steps,
            "dt": base.dt, "repeats": repeats, "config": source, "best_skin": best["skin"],
            "best_by": "relative_rate_median", "skins": rows}


def rank_skins(rows: list[dict], repeats: int) -> dict:
    """Set each skin row's "relative_rate_median" and return the fastest row.

    Paired comparison: in each round every skin's rate relative to the mean rate of all
    skins in that round (the machine's load, shared within a round, divides out); the
    median over rounds of that relative rate ranks the skins.

    Parameters
    ----------
    rows : list of dict
        One per skin, each with "skin" (r_L) and "seconds" (wall seconds of each round, `repeats` of them).
    repeats : int
        Rounds.

    Returns
    -------
    dict
        The row of the highest relative rate (the first of equals).
    """
    per_round = [[1.0 / row["seconds"][r] for row in rows] for r in range(repeats)]
    for k, row in enumerate(rows):
        row["relative_rate_median"] = statistics.median(rates[k] / statistics.fmean(rates) for rates in per_round)
    return max(rows, key=lambda row: row["relative_rate_median"])


def derive_table(document: dict) -> list[list[float]]:
    """The skin table from a record's raw timings: [[delta, x_s, skin]] per scene, in the record's order.

    Parameters
    ----------
    document : dict
        A record as --out writes it: "scenes", each with "delta", "x_s", "repeats" and
        "skins" (rows of "skin" and "seconds"). Derived fields in it are not read.

    Returns
    -------
    list of [delta, x_s, skin]
        Skin in r_L: the fastest of the scene by `rank_skins`.
    """
    table = []
    for scene in document["scenes"]:
        rows = [{"skin": row["skin"], "seconds": list(row["seconds"])} for row in scene["skins"]]
        table.append([scene["delta"], scene["x_s"], rank_skins(rows, scene["repeats"])["skin"]])
    return table


def write_package_data(document: dict, record_file: str, command: str, out: Path = DATA_OUT) -> dict:
    """Write the package data file of the skin table derived from `document` (a record read from record_file)."""
    return calibration.write(out, "skin", {"table": derive_table(document)}, command=command, description=DESCRIPTION,
                             record={"file": record_file, "commands": [document["command"]]})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", action="append", choices=sorted(SCENES), help="scene (repeatable; default all)")
    parser.add_argument("--n", type=int, default=6000)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skins", type=float, nargs="+", default=None,
                        help=f"skins to time (default {SKINS_COARSE} at delta >= 0.5, else {SKINS_FINE})")
    parser.add_argument("--configs", type=Path, default=None, metavar="DIR",
                        help="use DIR/<scene>.npz where present (from python -m granjam.bench --save-config DIR)")
    parser.add_argument("--out", type=Path, default=None, help="write the record (the measurements) here")
    parser.add_argument("--data-out", type=Path, default=DATA_OUT, help="the package data file (default %(default)s)")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="only write --data-out from the record FILE (no timing)")
    args = parser.parse_args(argv)
    command = " ".join(["python", "studies/calibration/skin_table.py", *(argv if argv is not None else sys.argv[1:])])
    if args.from_json is not None:
        write_package_data(json.loads(args.from_json.read_text()), str(args.from_json), command, args.data_out)
        print(f"wrote {args.data_out}")
        return 0
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps, --repeats: must be >= 1")
    if args.skins is not None and any(not s > 0.0 for s in args.skins):
        parser.error("--skins: every skin must be > 0")
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    document = {
        "command": command,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "load_average_at_start": os.getloadavg(),
                    "python": platform.python_version(), "numba_num_threads": os.environ.get("NUMBA_NUM_THREADS")},
        "note": "one core; skins of a scene interleaved per round; the machine is shared, so the load average "
                "is recorded with every timing and only skins within one scene are compared",
        "scenes": [],
    }
    for name in args.scene or list(SCENES):
        log(f"scene {name}")
        document["scenes"].append(measure_scene(name, args.n, args.steps, args.repeats, args.skins, args.configs, log))
    text = json.dumps(document, indent=1) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if {s["scene"] for s in document["scenes"]} == set(SCENES):
        write_package_data(document, str(args.out) if args.out else "(not written: no --out)", command, args.data_out)
        log(f"wrote {args.data_out}")
    else:
        log(f"not every scene measured: {args.data_out} left as it is")
    for s in document["scenes"]:
        log(f"{s['scene']:>10s}: best skin {s['best_skin']:g} ("
            + ", ".join(f"{row['skin']:g}: {row['particle_steps_per_s'] / 1e6:.2f}" for row in s["skins"]) + " M)")
    if not args.out:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
