"""LAMMPS peer benchmark: time LAMMPS on the very configuration granjam is timed on.

The model is the one of docs/design.md "Model" (paper section 2), in LAMMPS `units lj` with
r_L = 1 and density 1: normal force F = (kappa xi - gamma_n v_n) n for each overlapping
pair (kappa = 1, gamma_n = 0.038 absolute), no tangential force, no rotation, background
damping -gamma_b v (gamma_b = 0.038, `fix viscous`). Two LAMMPS pair styles express it:

* `pair_style granular` with `pair_coeff * * hooke 1.0 0.038 tangential linear_nohistory
  0.0 0.0 damping velocity` (damping force eta_n0 v_n, absolute), any size ratio;
* `pair_style gran/hooke 1.0 0.0 G 0.0 0.0 0` with G = gamma_n / m_eff (its damping is
  m_eff G v_n), only when every particle has the same mass.

`--check-model` verifies both against the analytic two-particle collision (restitution
e = exp(-eta t_c), contact time t_c = pi / sqrt(kappa/m_ij - eta^2), eta = gamma_n/(2 m_ij))
and `fix viscous` against exponential decay.

Timing: read the configuration (npz: pos (N,3), radius (N,), species (N,) int8, box,
vel (N,3)), run 200 warm-up steps, then time `run STEPS` with perf_counter; repeat on a
fresh LAMMPS instance (same start state) REPEATS times and keep the median. Every
(pair style, neighbor mode, skin) of the grid is timed; the best median is the peer figure.
One core: the LAMMPS Python module runs as an MPI singleton, no accelerator suffix,
OMP_NUM_THREADS=1.

    python -m studies.lammps_peer --make-scenes /tmp/granjam_scenes
    python -m studies.lammps_peer /tmp/granjam_scenes/*.npz --steps 2000 --repeats 3 \
        --granjam-json granjam_bench.json --out studies/results/lammps_peer.json
    python -m studies.lammps_peer --check-model

Interleaved (`--interleave`, for a shared machine whose load changes within seconds):
granjam (in process, with the engine model a protocol run of that packing uses, its
skin included) and each LAMMPS setting are timed alternately, one run each per round;
the ratio is the median over rounds of granjam / the round's best LAMMPS setting, and
every measurement carries the 1-minute load average.

    python -m studies.lammps_peer /tmp/scenes/mono.npz --pairs gran/hooke --neighbor bin \
        --skins 0.1 --repeats 7 --interleave --out studies/results/peer_mono.json

Matching granjam figures to configurations (`--granjam-json`): an entry matches a
configuration when its "scene" equals the configuration file's stem, or when its "config"
field (if any) has that stem. With `--run-granjam` each configuration's own subprocess
output is used (its single entry, or the one whose scene is the stem).
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]

from granjam.params import (  # noqa: E402
    LARGE,
    SMALL,
    box_length,
    contact_time,
    effective_mass,
    particle_counts,
    radii_and_species,
    restitution,
    sphere_mass,
)

KAPPA = 1.0
GAMMA_N = 0.038
GAMMA_B = 0.038
DT_FRACTION = 1.0 / 50.0
WARMUP_STEPS = 200

#: the four standard scenes of docs/design.md "Performance scenes": name -> (delta, x_s, phi)
SCENES = {
    "mono": (1.0, 0.0, 0.66),
    "d073-x04": (0.73, 0.4, 0.66),
    "d015-x01": (0.15, 0.1, 0.75),
    "d015-x04": (0.15, 0.4, 0.78),
}

PAIR_STYLES = ("granular", "gran/hooke")
NEIGHBOR_MODES = ("bin", "multi")


# --------------------------------------------------------------------------- LAMMPS loading

_LAMMPS_CLASS = None


def find_libmpi() -> Path:
    """Path of libmpi.so.12 shipped by the PyPI `mpich` wheel (or found under sys.prefix)."""
    candidates: list[Path] = []
    try:
        for f in importlib.metadata.distribution("mpich").files or ():
            if Path(str(f)).name == "libmpi.so.12":
                candidates.append(Path(f.locate()).resolve())
    except importlib.metadata.PackageNotFoundError:
        pass
    for prefix in {sys.prefix, sys.base_prefix, sys.exec_prefix}:
        candidates.append(Path(prefix) / "lib" / "libmpi.so.12")
    for path in candidates:
        if path.is_file():
            return path
    for prefix in {sys.prefix, sys.base_prefix}:
        for path in Path(prefix).glob("lib/**/libmpi.so.12"):
            return path.resolve()
    raise RuntimeError(
        "libmpi.so.12 not found: install the bench extra (pip install lammps mpich); looked in "
        + ", ".join(str(p) for p in candidates)
    )


def lammps_class():
    """The `lammps.lammps` class, after loading MPICH's libmpi globally (the wheel needs it)."""
    global _LAMMPS_CLASS
    if _LAMMPS_CLASS is None:
        ctypes.CDLL(str(find_libmpi()), mode=ctypes.RTLD_GLOBAL)
        from lammps import lammps

        _LAMMPS_CLASS = lammps
    return _LAMMPS_CLASS


def new_lammps(log_path: str | None = None):
    """A silent serial LAMMPS instance (no screen, no accelerator suffix; log only if asked)."""
    return lammps_class()(cmdargs=["-log", log_path or "none", "-screen", "none", "-nocite"])


# --------------------------------------------------------------------------- configurations


@dataclass(frozen=True)
class Config:
    """A packing in a cubic periodic box; lengths in r_L, density 1.

    pos : (N, 3) float64, wrapped into [0, box); radius : (N,) float64; species : (N,) int8
    (0 large, 1 small); box : cubic edge; vel : (N, 3) float64.
    """

    pos: np.ndarray
    radius: np.ndarray
    species: np.ndarray
    box: float
    vel: np.ndarray
    name: str = ""

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])

    @property
    def counts(self) -> tuple[int, int]:
        return int(np.sum(self.species == LARGE)), int(np.sum(self.species == SMALL))

    @property
    def phi(self) -> float:
        return float(np.sum(sphere_mass(self.radius)) / self.box**3)

    @property
    def monodisperse(self) -> bool:
        return bool(np.all(self.radius == self.radius[0]))


def wrap(pos: np.ndarray, box: float) -> np.ndarray:
    """Positions mapped into [0, box) (np.mod can round up to box itself)."""
    pos = np.mod(pos, box)
    return np.where(pos >= box, 0.0, pos)


def make_config(pos, radius, species, box, vel, name: str = "") -> Config:
    """Validate and fix dtypes; errors name the offending field."""
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    if radius.ndim != 1 or radius.size < 2:
        raise ValueError(f"radius: expected shape (N,) with N >= 2, got {radius.shape}")
    n = radius.size
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    vel = np.ascontiguousarray(vel, dtype=np.float64)
    species = np.ascontiguousarray(species)
    for field_name, arr, shape in (("pos", pos, (n, 3)), ("vel", vel, (n, 3)), ("species", species, (n,))):
        if arr.shape != shape:
            raise ValueError(f"{field_name}: expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{field_name}: contains non-finite values")
    if not np.all(np.isin(species, (LARGE, SMALL))):
        raise ValueError(f"species: values must be {LARGE} (large) or {SMALL} (small)")
    species = species.astype(np.int8)
    if not np.all(radius > 0.0):
        raise ValueError("radius: must be > 0")
    for code in (LARGE, SMALL):
        r = radius[species == code]
        if r.size and not np.allclose(r, r[0], rtol=1e-12, atol=0.0):
            raise ValueError(f"radius: species {code} particles have different radii")
    box = float(np.asarray(box).reshape(()))
    if not (math.isfinite(box) and box > 2.0 * 2.0 * radius.max()):
        raise ValueError(f"box: must be finite and exceed twice the largest contact distance, got {box}")
    return Config(wrap(pos, box), radius, species, box, vel, name)


def load_config(path: str | Path) -> Config:
    """Read a configuration npz (pos, radius, species, box, vel; other keys ignored)."""
    path = Path(path)
    with np.load(path) as data:
        missing = [k for k in ("pos", "radius", "species", "box", "vel") if k not in data.files]
        if missing:
            raise ValueError(f"{path}: {missing[0]}: missing from the configuration (has {data.files})")
        return make_config(data["pos"], data["radius"], data["species"], data["box"], data["vel"], path.stem)


def save_config(path: str | Path, config: Config, **extra) -> None:
    """Write a configuration npz in the shared format (extra arrays/scalars are added)."""
    np.savez(
        path, pos=config.pos, radius=config.radius, species=config.species, box=np.float64(config.box),
        vel=config.vel, **extra,
    )


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def default_dt(config: Config, fraction: float = DT_FRACTION) -> float:
    """dt = fraction * min t_c over the pair types present (LL, SS, LS), as granjam does."""
    masses = {code: float(sphere_mass(config.radius[config.species == code][0])) for code in (LARGE, SMALL)
              if np.any(config.species == code)}
    n_large, n_small = config.counts
    pairs = []
    if n_large >= 2:
        pairs.append((masses[LARGE], masses[LARGE]))
    if n_small >= 2:
        pairs.append((masses[SMALL], masses[SMALL]))
    if n_large and n_small:
        pairs.append((masses[LARGE], masses[SMALL]))
    return fraction * min(contact_time(effective_mass(a, b), KAPPA, GAMMA_N) for a, b in pairs)


def write_data_file(path: str | Path, config: Config) -> None:
    """LAMMPS data file, atom_style sphere: id type diameter density x y z; type = species + 1."""
    n = config.n
    lines = [
        "granjam configuration (lammps_peer.py)", "", f"{n} atoms", "2 atom types",
        f"0 {config.box!r} xlo xhi", f"0 {config.box!r} ylo yhi", f"0 {config.box!r} zlo zhi", "",
        "Atoms # sphere", "",
    ]
    ids = np.arange(1, n + 1)
    atoms = np.column_stack([config.species.astype(np.float64) + 1.0, 2.0 * config.radius,
                             np.ones(n), config.pos])
    lines += [f"{i} {int(a[0])} {a[1]!r} 1 {a[3]!r} {a[4]!r} {a[5]!r}" for i, a in zip(ids.tolist(), atoms.tolist())]
    lines += ["", "Velocities", ""]
    lines += [f"{i} {v[0]!r} {v[1]!r} {v[2]!r} 0 0 0" for i, v in zip(ids.tolist(), config.vel.tolist())]
    Path(path).write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- LAMMPS input


@dataclass(frozen=True)
class Setting:
    """One LAMMPS setting of the benchmark grid."""

    pair: str = "granular"
    neighbor: str = "bin"
    skin: float = 0.1
    integrator: str = "nve/sphere"

    def __post_init__(self):
        if self.pair not in PAIR_STYLES:
            raise ValueError(f"pair: must be one of {PAIR_STYLES}, got {self.pair!r}")
        if self.neighbor not in NEIGHBOR_MODES:
            raise ValueError(f"neighbor: must be one of {NEIGHBOR_MODES}, got {self.neighbor!r}")
        if not self.skin > 0.0:
            raise ValueError(f"skin: must be > 0, got {self.skin}")
        if self.integrator not in ("nve/sphere", "nve"):
            raise ValueError(f"integrator: must be nve/sphere or nve, got {self.integrator!r}")


def pair_commands(setting: Setting, config: Config) -> list[str]:
    """pair_style / pair_coeff lines for the model (see the module docstring)."""
    if setting.pair == "granular":
        return [
            "pair_style granular",
            f"pair_coeff * * hooke {KAPPA!r} {GAMMA_N!r} tangential linear_nohistory 0.0 0.0 damping velocity",
        ]
    if not config.monodisperse:
        raise ValueError("pair: gran/hooke scales its damping by each pair's m_eff; only valid for equal masses")
    m = float(sphere_mass(config.radius[0]))
    gamma_per_mass = GAMMA_N / effective_mass(m, m)
    return [f"pair_style gran/hooke {KAPPA!r} 0.0 {gamma_per_mass!r} 0.0 0.0 0", "pair_coeff * *"]


def input_commands(config: Config, setting: Setting, dt: float, data_path: str, viscous: bool = True) -> list[str]:
    """The full LAMMPS input (before any `run`) for this configuration and setting."""
    cmds = [
        "units lj",
        "atom_style sphere",
        "atom_modify map array",
        "boundary p p p",
        "comm_modify vel yes",
        f"read_data {data_path}",
        f"neighbor {setting.skin!r} {setting.neighbor}",
        "neigh_modify every 1 delay 0 check yes",
    ]
    if setting.neighbor == "multi":
        cmds.append("comm_modify mode multi vel yes")
    cmds += pair_commands(setting, config)
    cmds.append(f"fix integrate all {setting.integrator}")
    if viscous:
        cmds.append(f"fix background all viscous {GAMMA_B!r}")
    cmds += [f"timestep {dt!r}", "thermo 0"]
    return cmds


def open_lammps(config: Config, setting: Setting, dt: float, workdir: str, viscous: bool = True,
                log_path: str | None = None):
    """A LAMMPS instance holding the configuration, ready to `run`; returns (lmp, commands)."""
    data_path = os.path.join(workdir, f"{config.name or 'config'}.data")
    if not os.path.exists(data_path):
        write_data_file(data_path, config)
    cmds = input_commands(config, setting, dt, data_path, viscous)
    lmp = new_lammps(log_path)
    for c in cmds:
        lmp.command(c)
    return lmp, cmds


def gather(lmp, name: str, count: int) -> np.ndarray:
    """Per-atom array ordered by atom id."""
    n = lmp.get_natoms()
    return np.array(lmp.gather_atoms(name, 1, count)[:], dtype=np.float64).reshape(n, count)


# --------------------------------------------------------------------------- timing


def parse_run_log(text: str) -> dict:
    """LAMMPS's own figures from the summary of the last `run` in a log file."""
    import re

    out = {}
    patterns = {
        "loop_time_s": r"Loop time of ([0-9.eE+-]+) on",
        "neighbor_builds": r"Neighbor list builds = (\d+)",
        "dangerous_builds": r"Dangerous builds = (\d+)",
        "total_neighbors": r"Total # of neighbors = (\d+)",
    }
    for key, pattern in patterns.items():
        found = re.findall(pattern, text)
        if found:
            out[key] = float(found[-1]) if key == "loop_time_s" else int(found[-1])
    return out


def time_setting(config: Config, setting: Setting, dt: float, steps: int, repeats: int, workdir: str,
                 warmup: int = WARMUP_STEPS) -> dict:
    """Median particle-steps/s of `run steps` after `warmup` untimed steps, over repeats.

    Each repeat starts a fresh LAMMPS instance from the configuration, so every repeat
    times the same trajectory. The wall time (perf_counter around the timed `run`) is the
    figure; LAMMPS's own loop time, neighbor builds and neighbor count are kept beside it.
    """
    seconds, summaries, load = [], [], []
    log_path = os.path.join(workdir, "timed.log")
    for _ in range(repeats):
        lmp, cmds = open_lammps(config, setting, dt, workdir, log_path=log_path)
        try:
            lmp.command(f"run {warmup}")
            start = time.perf_counter()
            lmp.command(f"run {steps} pre no post yes")
            seconds.append(time.perf_counter() - start)
            n_atoms = lmp.get_natoms()
        finally:
            lmp.close()
        load.append(os.getloadavg()[0])
        summaries.append(parse_run_log(Path(log_path).read_text()))
        if n_atoms != config.n:
            raise RuntimeError(f"LAMMPS lost atoms: {n_atoms} of {config.n}")
    median = statistics.median(seconds)
    last = summaries[-1]
    return {
        **dataclasses.asdict(setting),
        "seconds": seconds,
        "particle_steps_per_s": config.n * steps / median,
        "particle_steps_per_s_fastest_repeat": config.n * steps / min(seconds),
        "loop_time_s": [s_.get("loop_time_s") for s_ in summaries],
        "neighbor_builds": last.get("neighbor_builds"),
        "dangerous_builds": last.get("dangerous_builds"),
        "neighbors_per_particle": 2.0 * last["total_neighbors"] / config.n if "total_neighbors" in last else None,
        "load_average_1min": load,
        "commands": [c.replace(workdir + os.sep, "") for c in cmds],
    }


def default_skins(config: Config) -> list[float]:
    """Skins scaled to the small radius r_min x (0.05, 0.1, 0.2, 0.3); below r_min = 0.5
    also (0.1, 0.2, 0.3) in r_L, since bin mode sizes its bins on the large cutoff."""
    r_min = float(config.radius.min())
    skins = {round(f * r_min, 6) for f in (0.05, 0.1, 0.2, 0.3)}
    if r_min < 0.5:
        skins |= {0.1, 0.2, 0.3}
    return sorted(skins)


def benchmark_config(path: Path, steps: int, repeats: int, dt: float | None, pairs, modes, skins,
                     integrator: str, workdir: str, log=print) -> dict:
    """Time every setting of the grid on one configuration; returns a JSON-ready record."""
    config = load_config(path)
    dt = default_dt(config) if dt is None else dt
    n_large, n_small = config.counts
    radius_small = float(config.radius[config.species == SMALL][0]) if n_small else None
    trials = []
    for pair in pairs:
        if pair == "gran/hooke" and not config.monodisperse:
            continue
        for mode in modes:
            for skin in (skins or default_skins(config)):
                setting = Setting(pair, mode, float(skin), integrator)
                trial = time_setting(config, setting, dt, steps, repeats, workdir)
                log(f"  {config.name:>10s}  {pair:10s} {mode:5s} skin {skin:<7g}"
                    f" {trial['particle_steps_per_s'] / 1e6:7.3f} M particle-steps/s"
                    f"  (s: {', '.join(f'{s:.3f}' for s in trial['seconds'])}; builds {trial['neighbor_builds']},"
                    f" load {max(trial['load_average_1min']):.1f})")
                trials.append(trial)
    best = max(trials, key=lambda t: t["particle_steps_per_s"])
    best_by_pair = {p: max((t for t in trials if t["pair"] == p), key=lambda t: t["particle_steps_per_s"])
                    for p in {t["pair"] for t in trials}}
    strip = lambda t: {k: v for k, v in t.items() if k != "commands"}  # noqa: E731
    return {
        "scene": config.name,
        "config": str(path),
        "config_sha256": file_sha256(path),
        "n": config.n,
        "n_large": n_large,
        "n_small": n_small,
        "delta": radius_small,
        "box": config.box,
        "phi": config.phi,
        "dt": dt,
        "steps": steps,
        "warmup_steps": WARMUP_STEPS,
        "repeats": repeats,
        "particle_steps_per_s": best["particle_steps_per_s"],
        "best": strip(best),
        "best_commands": best["commands"],
        "best_by_pair": best_by_pair,
        "trials": [strip(t) for t in trials],
    }


def granjam_once(config: Config, steps: int, warmup: int = WARMUP_STEPS) -> dict:
    """One in-process granjam timing of `steps` steps after `warmup` untimed ones, with the
    engine model a protocol run of this packing uses (granjam.bench.protocol_model)."""
    from granjam.bench import config_scene, protocol_model
    from granjam.engine import initial_forces, make_state, run

    as_dict = {"radius": config.radius, "species": config.species}
    delta, x_s, n_large, n_small = config_scene(as_dict)
    model = protocol_model(delta, x_s, n_large, n_small)
    state = make_state(config.pos, config.vel, config.radius, config.box, model, species=config.species)
    initial_forces(state)
    run(state, warmup)
    before = state.rebuilds
    start = time.perf_counter()
    run(state, steps)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "skin": model.skin, "dt": model.dt, "rebuilds": state.rebuilds - before,
            "neighbors_per_particle": 2.0 * state.pairs / config.n, "load_average_1min": os.getloadavg()[0]}


def benchmark_interleaved(path: Path, steps: int, repeats: int, dt: float | None, pairs, modes, skins,
                          integrator: str, workdir: str, log=print) -> dict:
    """granjam and every LAMMPS setting timed alternately, one run each per round.

    On a shared machine the load changes within seconds; alternating gives both codes
    the same conditions. Reported: medians over the rounds, the load average with each
    measurement, and per round the ratio granjam / best LAMMPS setting of that round
    (its median is `ratio_granjam_over_lammps`).
    """
    config = load_config(path)
    dt = default_dt(config) if dt is None else dt
    settings = [Setting(pair, mode, float(skin), integrator) for pair in pairs
                if not (pair == "gran/hooke" and not config.monodisperse)
                for mode in modes for skin in (skins or default_skins(config))]
    granjam_runs, lammps_runs = [], {s: [] for s in settings}
    granjam_once(config, 20, warmup=5)  # compile / load the Numba cache outside the timings
    if abs(dt - granjam_once(config, 1, warmup=0)["dt"]) > 1e-12 * dt:
        raise ValueError(f"--dt {dt} differs from the protocol's dt; the interleaved mode times the protocol's")
    rounds = []
    for r in range(repeats):
        g = granjam_once(config, steps)
        granjam_runs.append(g)
        best_round = None
        for setting in settings:
            t = time_setting(config, setting, dt, steps, 1, workdir)
            lammps_runs[setting].append(t)
            if best_round is None or t["particle_steps_per_s"] > best_round["particle_steps_per_s"]:
                best_round = t
        g_rate = config.n * steps / g["seconds"]
        rounds.append(
            {
                "granjam_particle_steps_per_s": g_rate,
                "granjam_load_1min": g["load_average_1min"],
                "lammps_best_particle_steps_per_s": best_round["particle_steps_per_s"],
                "lammps_best_setting": f"{best_round['pair']} {best_round['neighbor']} {best_round['skin']}",
                "lammps_load_1min": best_round["load_average_1min"][0],
                "ratio": g_rate / best_round["particle_steps_per_s"],
            }
        )
        log(
            f"  {config.name:>10s} round {r + 1}/{repeats}: granjam {g_rate / 1e6:.3f} M "
            f"(load {g['load_average_1min']:.1f}),"
            f" LAMMPS best {best_round['particle_steps_per_s'] / 1e6:.3f} M ({rounds[-1]['lammps_best_setting']}),"
            f" ratio {rounds[-1]['ratio']:.3f}"
        )
    per_setting = []
    for setting, runs in lammps_runs.items():
        seconds = [t["seconds"][0] for t in runs]
        per_setting.append(
            {
                **dataclasses.asdict(setting),
                "seconds": seconds,
                "particle_steps_per_s": config.n * steps / statistics.median(seconds),
                "neighbor_builds": runs[-1]["neighbor_builds"],
                "neighbors_per_particle": runs[-1]["neighbors_per_particle"],
                "load_average_1min": [t["load_average_1min"][0] for t in runs],
            }
        )
    best = max(per_setting, key=lambda t: t["particle_steps_per_s"])
    best_by_pair = {
        p: max((t for t in per_setting if t["pair"] == p), key=lambda t: t["particle_steps_per_s"])
        for p in {t["pair"] for t in per_setting}
    }
    g_seconds = [g["seconds"] for g in granjam_runs]
    g_rate = config.n * steps / statistics.median(g_seconds)
    return {
        "scene": config.name,
        "config": str(path),
        "config_sha256": file_sha256(path),
        "n": config.n,
        "n_large": config.counts[0],
        "n_small": config.counts[1],
        "box": config.box,
        "phi": config.phi,
        "dt": dt,
        "steps": steps,
        "warmup_steps": WARMUP_STEPS,
        "repeats": repeats,
        "interleaved": True,
        "particle_steps_per_s": best["particle_steps_per_s"],
        "best": best,
        "best_by_pair": best_by_pair,
        "trials": per_setting,
        "granjam": {
            "seconds": g_seconds,
            "skin": granjam_runs[0]["skin"],
            "dt": granjam_runs[0]["dt"],
            "rebuilds": [g["rebuilds"] for g in granjam_runs],
            "neighbors_per_particle": granjam_runs[-1]["neighbors_per_particle"],
            "load_average_1min": [g["load_average_1min"] for g in granjam_runs],
            "particle_steps_per_s": g_rate,
        },
        "granjam_particle_steps_per_s": g_rate,
        "ratio_of_medians": g_rate / best["particle_steps_per_s"],
        "ratio_granjam_over_lammps": statistics.median([x["ratio"] for x in rounds]),
        "ratio_per_round": [x["ratio"] for x in rounds],
        "rounds": rounds,
        "ratio_notes": [],
    }


# --------------------------------------------------------------------------- granjam side


def read_granjam_json(text: str) -> list[dict]:
    """Parse `python -m granjam.bench --json` output: a JSON list (or one object), possibly
    preceded by log lines."""
    text = text.strip()
    candidates = [text] + [text[i:] for i in range(len(text)) if text[i] in "[{" and (i == 0 or text[i - 1] == "\n")]
    for chunk in candidates:
        try:
            value = json.loads(chunk)
        except json.JSONDecodeError:
            continue
        return value if isinstance(value, list) else [value]
    raise ValueError("granjam output: no JSON list found")


def match_granjam(entries: list[dict], stem: str, only_entry_ok: bool = False) -> dict | None:
    """The entry for the configuration with file stem `stem` (see the module docstring)."""
    for e in entries:
        if e.get("scene") == stem or (e.get("config") and Path(str(e["config"])).stem == stem):
            return e
    if only_entry_ok and len(entries) == 1:
        return entries[0]
    return None


def run_granjam(path: Path, steps: int, repeats: int) -> list[dict]:
    """Run `python -m granjam.bench --config PATH --json --steps STEPS --repeats R` on one core."""
    env = dict(os.environ)
    env.setdefault("NUMBA_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    cmd = [
        sys.executable,
        "-m",
        "granjam.bench",
        "--config",
        str(path),
        "--json",
        "--steps",
        str(steps),
        "--repeats",
        str(repeats),
    ]
    proc = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return read_granjam_json(proc.stdout)


def attach_granjam(record: dict, entry: dict | None) -> None:
    """Add granjam's figure and the ratio granjam/LAMMPS (with consistency notes)."""
    if entry is None:
        return
    notes = []
    if entry.get("n") is not None and int(entry["n"]) != record["n"]:
        notes.append(f"N differs ({entry['n']})")
    if entry.get("dt") is not None and not math.isclose(float(entry["dt"]), record["dt"], rel_tol=1e-9):
        notes.append(f"dt differs ({entry['dt']:.6g})")
    if entry.get("steps") is not None and int(entry["steps"]) != record["steps"]:
        notes.append(f"steps differ ({entry['steps']})")
    g = float(entry["particle_steps_per_s"])
    record["granjam"] = entry
    record["granjam_particle_steps_per_s"] = g
    record["ratio_granjam_over_lammps"] = g / record["particle_steps_per_s"]
    record["ratio_notes"] = notes


# --------------------------------------------------------------------------- model check


def _two_body(r1: float, r2: float, pair: str, dt_fraction: float = 1.0 / 2000.0) -> dict:
    """Head-on collision of two spheres in LAMMPS; measured vs analytic e and t_c."""
    m1, m2 = float(sphere_mass(r1)), float(sphere_mass(r2))
    m_ij = effective_mass(m1, m2)
    t_c = contact_time(m_ij, KAPPA, GAMMA_N)
    dt = dt_fraction * t_c
    v_rel = 0.05
    box = 20.0
    x1, x2 = box / 2 - r1, box / 2 + r2 + 0.5 * v_rel * dt  # touching after half a step
    config = make_config(
        np.array([[x1, box / 2, box / 2], [x2, box / 2, box / 2]]),
        np.array([r1, r2]),
        np.array([LARGE if r == 1.0 else SMALL for r in (r1, r2)], np.int8),
        box,
        np.array([[v_rel * m2 / (m1 + m2), 0, 0], [-v_rel * m1 / (m1 + m2), 0, 0]]),
        "two",
    )
    with tempfile.TemporaryDirectory() as workdir:
        lmp, _ = open_lammps(config, Setting(pair, "bin", 0.5), dt, workdir, viscous=False)
        try:
            lmp.command(f"variable gap equal x[2]-x[1]-{r1 + r2!r}")
            lmp.command(f'fix gap all print 1 "${{gap}}" file {workdir}/gap.txt screen no')
            lmp.command(f"run {int(2.0 * t_c / dt)}")
            v = gather(lmp, "v", 3)
        finally:
            lmp.close()
        gap = np.loadtxt(f"{workdir}/gap.txt", comments="#")
    e_measured = (v[1, 0] - v[0, 0]) / v_rel
    t_measured = np.sum(gap < 0.0) * dt
    return {
        "pair": pair,
        "r1": r1,
        "r2": r2,
        "m_ij": m_ij,
        "e": e_measured,
        "e_theory": restitution(m_ij, KAPPA, GAMMA_N),
        "t_c": t_measured,
        "t_c_theory": t_c,
        "dt": dt,
    }


def _viscous_decay() -> dict:
    """One free sphere under fix viscous: v(t) = v0 exp(-gamma_b t / m)."""
    r, v0, dt, steps = 0.5, 1.0, 0.002, 10000
    m = float(sphere_mass(r))
    config = make_config(
        np.array([[1.0, 3, 3], [6.0, 9, 9]]),
        np.array([r, r]),
        np.array([LARGE, LARGE], np.int8),
        12.0,
        np.array([[v0, 0, 0], [0, 0, 0]]),
        "visc",
    )
    with tempfile.TemporaryDirectory() as workdir:
        lmp, _ = open_lammps(config, Setting("granular", "bin", 0.1), dt, workdir)
        try:
            lmp.command(f"run {steps}")
            v = gather(lmp, "v", 3)
        finally:
            lmp.close()
    return {"v": v[0, 0], "v_theory": v0 * math.exp(-GAMMA_B * steps * dt / m)}


def check_model(log=print) -> bool:
    """Compare LAMMPS to the analytic model; True when every check passes."""
    ok = True
    log("two-particle collision (dt = t_c/2000): e = exp(-eta t_c), t_c = pi/sqrt(kappa/m_ij - eta^2)")
    cases = [
        ("granular", 1.0, 1.0),
        ("granular", 0.15, 0.15),
        ("granular", 1.0, 0.15),
        ("granular", 1.0, 0.73),
        ("granular", 0.73, 0.73),
        ("gran/hooke", 1.0, 1.0),
    ]
    for pair, r1, r2 in cases:
        res = _two_body(r1, r2, pair)
        good = (
            math.isclose(res["e"], res["e_theory"], rel_tol=2e-3)
            and abs(res["t_c"] - res["t_c_theory"]) <= 3 * res["dt"]
        )
        ok &= good
        log(
            f"  {pair:10s} r=({r1:g},{r2:g}) m_ij={res['m_ij']:.5f}  e {res['e']:.5f} (theory {res['e_theory']:.5f})"
            f"  t_c {res['t_c']:.4f} (theory {res['t_c_theory']:.4f})  {'ok' if good else 'FAIL'}"
        )
    res = _viscous_decay()
    good = math.isclose(res["v"], res["v_theory"], rel_tol=1e-3)
    ok &= good
    log(f"  fix viscous {GAMMA_B}: v {res['v']:.6f} (theory {res['v_theory']:.6f})  {'ok' if good else 'FAIL'}")
    return ok


# --------------------------------------------------------------------------- scene generation


def make_scene(
    name: str,
    n: int = 6000,
    seed: int = 0,
    phi_ini: float = 0.3,
    compress_steps: int = 4000,
    relax_steps: int = 4000,
    log=print,
) -> Config:
    """Standard scene relaxed by LAMMPS (deterministic for a given seed).

    Random placement at phi_ini; compression to the scene's phi with fix deform (remap x)
    over compress_steps under nve/limit (0.02 r_min per step); compress_steps/2 more
    limited steps at the final box; relax_steps of free nve/sphere. fix viscous 0.038 and
    the model's pair style act throughout; dt = t_c,min/50.
    """
    delta, x_s, phi = SCENES[name]
    n_large, n_small = particle_counts(n, delta, x_s)
    radius, species = radii_and_species(n_large, n_small, delta)
    box, box_ini = box_length(radius, phi), box_length(radius, phi_ini)
    rng = np.random.default_rng(seed)
    start = make_config(
        rng.uniform(0.0, box_ini, (radius.size, 3)), radius, species, box_ini, np.zeros((radius.size, 3)), name
    )
    dt = default_dt(start)
    r_min = float(radius.min())
    with tempfile.TemporaryDirectory() as workdir:
        lmp, _ = open_lammps(start, Setting("granular", "multi" if r_min < 0.5 else "bin", 0.2 * r_min), dt, workdir)
        try:
            lmp.command("unfix integrate")
            lmp.command(f"fix integrate all nve/limit {0.02 * r_min!r}")
            lmp.command(f"fix squeeze all deform 1 x final 0 {box!r} y final 0 {box!r} z final 0 {box!r} remap x")
            lmp.command(f"run {compress_steps}")
            lmp.command("unfix squeeze")
            lmp.command(f"run {compress_steps // 2}")
            lmp.command("unfix integrate")
            lmp.command("fix integrate all nve/sphere")
            lmp.command(f"run {relax_steps}")
            box_now = lmp.extract_box()
            pos, vel = gather(lmp, "x", 3), gather(lmp, "v", 3)
        finally:
            lmp.close()
    lo, hi = np.array(box_now[0]), np.array(box_now[1])
    if not np.allclose(hi - lo, box, rtol=1e-12):
        raise RuntimeError(f"box after compression {hi - lo}, expected {box}")
    config = make_config(pos - lo, radius, species, box, vel, name)
    overlap_max = max_relative_overlap(config)
    ke = 0.5 * float(np.sum(sphere_mass(radius)[:, None] * vel**2)) / n
    log(
        f"  {name}: N_L={n_large} N_S={n_small} box={box:.4f} phi={config.phi:.4f} dt={dt:.5g}"
        f"  max overlap/min(r_i, r_j)={overlap_max:.3f}  KE/N={ke:.3g}"
    )
    return config


def max_relative_overlap(config: Config) -> float:
    """Largest xi / min(r_i, r_j) over all pairs, xi = r_i + r_j - |r_ij| (minimum image)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(config.pos, boxsize=config.box)
    pairs = tree.query_pairs(2.0 * float(config.radius.max()), output_type="ndarray")
    if pairs.size == 0:
        return 0.0
    d = config.pos[pairs[:, 0]] - config.pos[pairs[:, 1]]
    d -= config.box * np.round(d / config.box)
    r_i, r_j = config.radius[pairs[:, 0]], config.radius[pairs[:, 1]]
    xi = r_i + r_j - np.linalg.norm(d, axis=1)
    return float(max((xi / np.minimum(r_i, r_j)).max(), 0.0))


# --------------------------------------------------------------------------- report


def machine_info() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    lmp = new_lammps()
    try:
        version = lmp.version()
    finally:
        lmp.close()
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "lammps_version": version,
        "lammps_python_package": importlib.metadata.version("lammps"),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }


def format_table(records: list[dict]) -> str:
    head = (
        f"{'scene':>10s} {'N':>6s} {'dt':>9s} {'pair':>10s} {'neighbor':>8s} {'skin':>7s} {'builds':>6s}"
        f" {'neigh/p':>7s} {'LAMMPS Mps/s':>12s}"
    )
    with_granjam = any("granjam_particle_steps_per_s" in r for r in records)
    if with_granjam:
        head += f" {'granjam Mps/s':>13s} {'granjam/LAMMPS':>14s}"
    lines = [head, "-" * len(head)]
    for r in records:
        rows = sorted(r["best_by_pair"].values(), key=lambda t: -t["particle_steps_per_s"])
        for k, t in enumerate(rows):
            first = k == 0
            line = (
                f"{r['scene'] if first else '':>10s} {r['n'] if first else '':>6} "
                f"{format(r['dt'], '9.5f') if first else '':>9s} {t['pair']:>10s} {t['neighbor']:>8s} {t['skin']:>7g}"
                f" {t['neighbor_builds'] if t['neighbor_builds'] is not None else '?':>6} "
                f"{t['neighbors_per_particle'] or float('nan'):>7.2f} {t['particle_steps_per_s'] / 1e6:>12.3f}"
            )
            if with_granjam and k == 0 and "granjam_particle_steps_per_s" in r:
                line += f" {r['granjam_particle_steps_per_s'] / 1e6:>13.3f} {r['ratio_granjam_over_lammps']:>14.3f}"
                if r["ratio_notes"]:
                    line += "  (" + "; ".join(r["ratio_notes"]) + ")"
            lines.append(line)
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("configs", nargs="*", type=Path, help="configuration npz files (pos, radius, species, box, vel)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps per repeat (default 2000)")
    p.add_argument("--repeats", type=int, default=3, help="repeats; the median is reported (default 3)")
    p.add_argument("--dt", type=float, default=None, help="time step (default t_c,min/50 of the pair types present)")
    p.add_argument(
        "--pairs",
        nargs="+",
        default=list(PAIR_STYLES),
        choices=PAIR_STYLES,
        help="pair styles to time (gran/hooke only on monodisperse configurations)",
    )
    p.add_argument("--neighbor", nargs="+", default=list(NEIGHBOR_MODES), choices=NEIGHBOR_MODES)
    p.add_argument(
        "--skins",
        nargs="+",
        type=float,
        default=None,
        help="neighbor skins in r_L (default: r_min x (0.05, 0.1, 0.2, 0.3), plus 0.1, 0.2, 0.3 if r_min < 0.5)",
    )
    p.add_argument("--integrator", default="nve/sphere", choices=("nve/sphere", "nve"))
    p.add_argument("--json", action="store_true", help="print the JSON document instead of the table")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON document to this file")
    p.add_argument(
        "--granjam-json",
        type=Path,
        default=None,
        help="output of `python -m granjam.bench --json`, to print the ratio granjam/LAMMPS",
    )
    p.add_argument(
        "--run-granjam",
        action="store_true",
        help="run `python -m granjam.bench --config FILE --json --steps STEPS --repeats R` per configuration",
    )
    p.add_argument(
        "--interleave",
        action="store_true",
        help="alternate granjam (in process, the protocol's engine model) and each LAMMPS setting, one "
        "run each per round, REPEATS rounds; ratio = median over rounds of granjam / best LAMMPS",
    )
    p.add_argument(
        "--make-scenes",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the four standard scenes, relaxed by LAMMPS, as DIR/<scene>.npz",
    )
    p.add_argument("--n", type=int, default=6000, help="particles per scene for --make-scenes (default 6000)")
    p.add_argument("--seed", type=int, default=0, help="placement seed for --make-scenes")
    p.add_argument(
        "--check-model",
        action="store_true",
        help="verify the LAMMPS model against the analytic two-particle collision and exit",
    )
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps: must be >= 1")
    if args.repeats < 1:
        p.error("--repeats: must be >= 1")
    if args.dt is not None and not args.dt > 0.0:
        p.error("--dt: must be > 0")
    if not (args.configs or args.make_scenes or args.check_model):
        p.error("give configuration files, --make-scenes DIR or --check-model")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if args.json else (lambda *a: print(*a, flush=True))
    if args.check_model:
        return 0 if check_model(log) else 1
    if args.make_scenes:
        args.make_scenes.mkdir(parents=True, exist_ok=True)
        log(f"relaxing the standard scenes in LAMMPS (N = {args.n}, seed {args.seed})")
        for name in SCENES:
            config = make_scene(name, args.n, args.seed, log=log)
            save_config(args.make_scenes / f"{name}.npz", config)
        if not args.configs:
            return 0
    granjam_entries = read_granjam_json(args.granjam_json.read_text()) if args.granjam_json else []
    document = {
        "command": " ".join(["python", "-m", "studies.lammps_peer", *(argv if argv is not None else sys.argv[1:])]),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine_info(),
        "results": [],
    }
    with tempfile.TemporaryDirectory() as workdir:
        for path in args.configs:
            log(f"timing {path}")
            bench = benchmark_interleaved if args.interleave else benchmark_config
            record = bench(
                path,
                args.steps,
                args.repeats,
                args.dt,
                args.pairs,
                args.neighbor,
                args.skins,
                args.integrator,
                workdir,
                log,
            )
            if args.interleave:
                pass
            elif args.run_granjam:
                attach_granjam(
                    record, match_granjam(run_granjam(path, args.steps, args.repeats), path.stem, only_entry_ok=True)
                )
            elif granjam_entries:
                entry = match_granjam(granjam_entries, path.stem)
                if entry is None:
                    log(f"  no granjam entry for scene {path.stem!r}")
                attach_granjam(record, entry)
            document["results"].append(record)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(document, indent=1) + "\n")
    if args.json:
        print(json.dumps(document, indent=1))
    else:
        print()
        print(format_table(document["results"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
