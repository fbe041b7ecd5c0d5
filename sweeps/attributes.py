"""CF-style attributes of the study store (docs/design.md "Self-describing store").

Every array of the store carries ``long_name``, ``units`` and ``description`` (with the
paper's equation or section), so that plain ``xarray.open_zarr`` shows what a variable
is; the root group carries ``title``, ``source``, ``history``, ``protocol``,
``references`` and the shared run parameters one attribute each. The tables here are
the one place that says what a stored name means; sweeps.store.describe writes them into a
store and sweeps.reductions onto its reductions. Pure tables and functions of them: this
module reads and writes no file and imports nothing of sweeps.

Units follow the model's dimensionless units (granjam.params): length r_L (large
radius), mass rho r_L^3, stiffness kappa, time sqrt(rho r_L^3 / kappa). "1" marks a
dimensionless number (a count, a fraction, an order parameter, a label).
"""

from __future__ import annotations

import math

#: the paper, as the store's ``references`` attribute cites it
PAPER = ("J. C. Petit and M. Sperl, Structural transitions in jammed asymmetric bidisperse "
         "granular packings (observables: section 2; S(q): eq. 2; Q~l: eq. 3)")

_PRESSURE = "kappa r_L^-1"  # force kappa r_L per area r_L^2
_ENERGY = "kappa r_L^2"
_TIME = "(rho r_L^3 / kappa)^(1/2)"


def _a(long_name: str, units: str, description: str) -> dict:
    return {"long_name": long_name, "units": units, "description": description}


#: the store's dimension coordinates
COORDINATES = {
    "delta": _a("size ratio r_S / r_L", "1", "small over large particle radius (paper section 2)"),
    "x_s": _a("volume concentration of small particles X_S", "1",
              "X_S = N_S delta^3 / (N_L + N_S delta^3) (paper section 2)"),
    "seed": _a("random seed", "1", "seed of the random initial placement; runs that differ only in it are replicas"),
    "branch": _a("compression branch", "1", "load: phi increasing to phi_max; unload: phi decreasing back to phi_0"),
    "phi": _a("packing fraction phi", "1",
              "volume of the spheres over the box volume; samples on the grid k * phi_step (paper section 2)"),
}

#: per-run coordinates over (delta, x_s, seed), kept by the coordinator from runs/<run_id>/status.json
RUN_COORDINATES = {
    "run_id": _a("run identifier", "1",
                 "16 hex digits of sha256 over the run's resolved parameters; its files are runs/<run_id>/; "
                 "empty where the grid has no run"),
    "status": _a("run status", "1",
                 "done, damaged (done, but a file it wrote is missing or altered), failed or missing, copied by the "
                 "sweep coordinator from runs/<run_id>/status.json "
                 "(the source of truth) as runs finish; only done runs hold valid series"),
    "steps": _a("integration steps of the run", "1",
                "time steps of all phases (compression, relaxation, load, unload)"),
    "dt": _a("time step", _TIME, "dt_fraction times the smallest contact time of the run's pair types"),
    "wall_s": _a("wall time of the run", "s",
                 "wall-clock seconds of the protocol on one single-threaded worker, Numba compilation excluded "
                 "(compile_s)"),
    "cpu_s": _a("CPU time of the run", "s",
                "CPU seconds of the thread that ran the protocol (earlier attempts resumed from a checkpoint "
                "included), Numba compilation excluded; the cost figure called core-hours. NaN for runs stored "
                "before it was recorded"),
    "compile_s": _a("compile time of the run", "s",
                    "wall-clock seconds the run spent compiling or loading Numba kernels (first run on a fresh "
                    "worker)"),
    "particle_steps": _a("particle-steps of the run", "1", "steps times the particle number N (the cost measure)"),
    "x_s_realised": _a("realised small-particle volume concentration X_S", "1",
                       "N_S delta^3 / (N_L + N_S delta^3) of the run's particle counts after N_S was rounded "
                       "to an integer (paper section 2); the grid's x_s is the nominal value"),
}

_CONFIG_NAMES = {"all": "all particles, all contacts", "LL": "large particles, their large contacts",
                 "SS": "small particles, their small contacts", "LS": "large particles, their small contacts",
                 "SL": "small particles, their large contacts"}

#: the scalar series of a run, dims (delta, x_s, seed, branch, phi)
SERIES = {
    "pressure": _a("pressure P", _PRESSURE,
                   "virial pressure (2 E_kin + sum over contacts r_ij . F_ij) / (3 V), elastic and kinetic parts"),
    "kinetic_energy": _a("kinetic energy E_kin", _ENERGY, "sum over particles of m v^2 / 2"),
    "z": _a("mean coordination number", "1", "2 M / N with M contacts among all N particles, rattlers included"),
    "overlap_mean": _a("mean overlap", "r_L", "mean of r_i + r_j - |r_ij| over contacts (0 without contacts)"),
    "overlap_max": _a("largest overlap", "r_L", "largest r_i + r_j - |r_ij| over contacts (0 without contacts)"),
    "contacts_LL": _a("large-large contacts", "1", "number of contacts between two large particles"),
    "contacts_SS": _a("small-small contacts", "1", "number of contacts between two small particles"),
    "contacts_LS": _a("large-small contacts", "1", "number of contacts between a large and a small particle"),
    "n_L": _a("fraction of all particles that are large and in contact", "1",
              "n_L = N^c_L / N: large particles with at least one contact over all N (paper section 3)"),
    "n_S": _a("fraction of all particles that are small and in contact", "1",
              "n_S = N^c_S / N: small particles with at least one contact over all N (paper section 3)"),
    "n_L_nr": _a("fraction of all particles that are large and in the rattler-free backbone", "1",
                 "as n_L after iterative removal of particles with fewer than 4 contacts"),
    "n_S_nr": _a("fraction of all particles that are small and in the rattler-free backbone", "1",
                 "as n_S after iterative removal of particles with fewer than 4 contacts"),
    "rattlers": _a("rattlers", "1", "particles removed iteratively for fewer than 4 contacts, contactless ones "
                                    "included"),
}
for _config, _what in _CONFIG_NAMES.items():
    for _ell in (3, 4, 6, 8):
        SERIES[f"q_{_config}{_ell}"] = _a(
            f"local contact orientational order Q~{_ell} ({_config})", "1",
            f"paper eq. 3 at l = {_ell}, over {_what}; (1/N) sum with N all particles; a particle without such "
            "contacts counts 0",
        )

#: a run's kept configurations (runs/<run_id>/configurations), dims (K[, N[, 3]])
CONFIGURATIONS = {
    "pos": _a("particle positions", "r_L", "centres in the periodic box [0, box)^3, shape (K, N, 3)"),
    "radius": _a("particle radii", "r_L", "1 for large particles, delta for small ones"),
    "species": _a("particle species", "1", "0 large, 1 small"),
    "q6": _a("per-particle contact order q6", "1", "the bracket of paper eq. 3 at l = 6 over all contacts (0 without)"),
    "phi": COORDINATES["phi"],
    "box": _a("box edge", "r_L", "edge of the cubic periodic box"),
}

#: a run's fine unloading series (runs/<run_id>/fine), dim "sample"
FINE = {name: SERIES[name] for name in ("pressure", "z", "n_L", "n_S", "n_L_nr", "n_S_nr")}
FINE["phi"] = _a("packing fraction phi", "1", "unloading samples: every grid point and the sub-samples near "
                                              "transitions")

#: partial structure factors (paper eq. 2), for any store part that keeps S(q)
STRUCTURE = {
    "q": _a("wave number q", "r_L^-1", "|q| of the shell, q = 2 pi |n| / box"),
    "s": _a("total structure factor S(q)", "1", "S_LL + S_SS + 2 S_LS (paper eq. 2)"),
    "s_ll": _a("partial structure factor S_LL(q)", "1", "paper eq. 2 for nu = beta = L, normalised by all N"),
    "s_ss": _a("partial structure factor S_SS(q)", "1", "paper eq. 2 for nu = beta = S, normalised by all N"),
    "s_ls": _a("partial structure factor S_LS(q)", "1", "paper eq. 2 for nu = L, beta = S, normalised by all N"),
}

_AT_PHI_J = "at the unloading sample at the lowest grid phi >= phi_J (dim at: phi_j, phi_j_2)"

#: the report's reductions (<store>/reductions/<name>.zarr, sweeps.reductions), per run or per (delta, x_s)
REDUCTIONS = {
    "phi_j_L": _a("jamming density of the large particles phi_J^L", "1",
                  "the steepest step of the five-point dn_L/dphi on unloading, parabolic sub-grid refinement "
                  "(paper section 3; rule: granjam.analysis.jamming)"),
    "phi_j_S": _a("jamming density of the small particles phi_J^S", "1",
                  "the highest-phi step of the five-point dn_S/dphi on unloading that brings >= 20 % of the small "
                  "particles "
                  "into contact, parabolic sub-grid refinement "
                  "(paper section 3; rule: granjam.analysis.jamming)"),
    "phi_j": _a("first jamming density phi_J", "1", "the lower of phi_J^L and phi_J^S with two transitions, else their "
                                                    "mean"),
    "phi_j_2": _a("second jamming density", "1", "the higher of phi_J^L and phi_J^S; runs with two transitions only"),
    "gap": _a("jamming gap phi_J^S - phi_J^L", "1", "where both are found"),
    "resolution": _a("resolution of phi_J on the grid", "1", "grid spacing that limits phi_J^L and phi_J^S "
                                                             "(find_phi_j)"),
    "phi_j_L_fine": _a("sub-grid jamming density of the large particles", "1",
                       "sharpest step of n_L in the run's fine series within 2 grid steps of phi_J^L"),
    "phi_j_S_fine": _a("sub-grid jamming density of the small particles", "1",
                       "sharpest step of n_S in the run's fine series within 2 grid steps of phi_J^S"),
    "fine_resolution": _a("resolution of the fine series", "1", "finest phi spacing of the run's fine series"),
    "found_L": _a("phi_J^L found", "1", "a transition of the large particles stands out of the curve (find_phi_j)"),
    "found_S": _a("phi_J^S found", "1", "a transition of the small particles stands out of the curve (find_phi_j)"),
    "two_transitions": _a("two jamming transitions", "1", "both found and |phi_J^S - phi_J^L| > max(0.008, 3 dphi)"),
    "done": _a("run done", "1", "the run's status.json says done"),
    "failed": _a("run failed", "1", "the run's status.json says failed"),
    "damaged": _a("run damaged", "1", "the run was done but a file it wrote is missing or altered; left out of every "
                                      "mean"),
    "n_runs": _a("runs in the cell", "1", "runs of the store's specs at this (delta, x_s)"),
    "n_done": _a("done runs in the cell", "1", "seeds whose run is done"),
    "n_failed": _a("failed runs in the cell", "1", "seeds whose run failed"),
    "n_damaged": _a("damaged runs in the cell", "1", "seeds whose done run lost or altered a file it wrote (recomputed "
                                                     "by a rerun)"),
    "two_fraction": _a("fraction of done seeds with two transitions", "1", "NaN without done seeds"),
    "two_transitions_cell": _a("two transitions in the cell", "1", "two_fraction > 0.5"),
    "x_star": _a("meeting concentration X*_S", "1",
                 "zero of the interpolated gap between the last two-transition X_S and the next one (paper section 3)"),
    "x_star_grid": _a("first sampled X_S past X*_S", "1", "lowest sampled X_S above the last two-transition cell"),
    "x_s_end": _a("lowest X_S of the second transition line", "1", "the paper's X°_S"),
    "phi_sampled": _a("packing fraction of the Q~l sample", "1", _AT_PHI_J),
    "ell_LS": _a("degree l of the paper's LS column", "1", "8 for delta >= 0.4717 (nearer cubic), 6 below"),
    "ell_SL": _a("degree l of the paper's SL column", "1", "8 for delta >= 0.4717 (nearer cubic), 3 below"),
    "at": _a("where Q~l is sampled", "1", "index into the group attribute at: 0 phi_j, 1 phi_j_2"),
}
for _config in ("LL", "SS", "LS", "SL"):
    REDUCTIONS[f"q_paper_{_config}"] = _a(
        f"local contact orientational order Q~l ({_config}) at the paper's l", "1",
        f"paper eq. 3 over {_CONFIG_NAMES[_config]}; l = 6 for LL and SS, ell_LS / ell_SL for LS / SL; {_AT_PHI_J}",
    )

#: seed statistics of a reduction variable <name>_<statistic> (sweeps.reductions.seed_statistics)
STATISTICS = {
    "mean": ("seed mean of {}", None),
    "std": ("sample standard deviation over seeds of {}", None),
    "count": ("seeds counted for {}", "1"),
}


def reduction_attrs(name: str) -> dict:
    """long_name, units and description of a reductions variable; {} for a name no table knows."""
    base, _, statistic = name.rpartition("_")
    if statistic in STATISTICS and base:
        attrs = reduction_attrs(base)
        if not attrs:
            return {}
        long_name, units = STATISTICS[statistic]
        return {"long_name": long_name.format(attrs["long_name"]), "units": units or attrs["units"],
                "description": f"{statistic} over the done seeds where it is defined; of: {attrs['description']}"}
    if name in REDUCTIONS:
        return dict(REDUCTIONS[name])
    if name in SERIES:
        attrs = dict(SERIES[name])
        attrs["description"] += "; " + _AT_PHI_J
        return attrs
    return dict(COORDINATES.get(name, {}))


def describe_reduction(ds):
    """A copy of reductions Dataset `ds` with long_name, units (and a description unless it has one) on every
    variable."""
    out = ds.copy()
    for name in out.variables:
        out[name].attrs = {**reduction_attrs(str(name)), **out[name].attrs}
    return out


#: what the root group's parameter attributes say where the shared value depends on (delta, x_s)
PER_RUN = "per run: depends on (delta, x_s), see runs/<run_id>/status.json"


def store_variable_attrs(name: str) -> dict:
    """long_name, units and description of a root array of the store; {} for a name no table knows."""
    for table in (COORDINATES, RUN_COORDINATES, SERIES):
        if name in table:
            return dict(table[name])
    return {}


def shared_parameters(run_params: dict, cells) -> dict:
    """{RunParams field: value} shared by the store's runs (grid fields excluded), PER_RUN where they differ.

    run_params : the store's shared [run] parameters (SweepSpec.run_defaults); cells :
    (delta, x_s, seed) of its runs. Values are the resolved parameters (phi_0, phi_max and
    rate_unload filled in per run, then compared).
    """
    from granjam.params import RunParams

    given = {k: v for k, v in run_params.items() if v is not None}
    resolved = [RunParams.from_dict({**given, "delta": d, "x_s": x, "seed": int(s)}).to_dict() for d, x, s in cells]
    if not resolved:
        return {k: v for k, v in run_params.items() if v is not None}
    out = {}
    for name in resolved[0]:
        if name in ("delta", "x_s", "seed"):
            continue
        values = {r[name] for r in resolved}
        out[name] = values.pop() if len(values) == 1 else PER_RUN
    return out


def protocol_text(params: dict) -> str:
    """One readable sentence of the protocol with the store's shared parameters (paper section 2;
    RunParams.protocol "quasistatic": docs/design.md "Quasi-static protocol"); a sentence on the
    particle order follows only where order_seed is set and not 0."""
    text = _protocol_sentence(params)
    order_seed = params.get("order_seed", 0)
    if order_seed not in (0, None):
        text += (f" The placed particle arrays are permuted with order_seed = {_fmt(order_seed)} (the same start "
                 "state as order_seed 0, another array order and so another floating-point summation order).")
    return text


def _protocol_sentence(params: dict) -> str:
    g = lambda name: _fmt(params.get(name, "?"))  # noqa: E731
    if params.get("protocol", "dynamic") == "quasistatic_unload":
        return (
            f"protocol = quasistatic_unload: {g('n')} spheres placed at random at phi_ini = {g('phi_ini')} (velocity "
            f"components uniform in [-v_ini, v_ini], v_ini = {g('v_ini')}), compressed isotropically at rate_compress "
            f"= "
            f"{g('rate_compress')} to phi_0 = {g('phi_0')}, minimised (FIRE 2.0), loaded dynamically at rate_load = "
            f"{g('rate_load')} to phi_max = {g('phi_max')} (linear spring-dashpot, gamma_n = {g('gamma_n')}, "
            f"gamma_b = {g('gamma_b')}; the load branch's samples are these moving states), minimised again, then "
            f"brought back to phi_0 through every grid point phi = k phi_step (phi_step = {g('phi_step')}) by affine "
            f"steps, each followed by a FIRE 2.0 minimisation (converged at max |F_i| <= fire_force_tol = "
            f"{g('fire_force_tol')} x the mean contact force, or no overlap above 1e-9 r_L; at most fire_max_steps = "
            f"{g('fire_max_steps')} steps; contacts of minimised states: overlaps above 1e-9 r_L); unloading intervals "
            f"where n_L or n_S changes by more than near_change = {g('near_change')} are bisected down to "
            f"phi_resolution = {g('phi_resolution')}; kappa = {g('kappa')}; dt = {g('dt_fraction')} t_c,min; rates "
            f"in phi per unit time {_TIME} (docs/design.md)."
        )
    if params.get("protocol", "dynamic") == "quasistatic":
        return (
            f"protocol = quasistatic: {g('n')} spheres placed at random at phi_ini = {g('phi_ini')} (velocity "
            f"components uniform in [-v_ini, v_ini], v_ini = {g('v_ini')}), compressed isotropically at rate_compress "
            f"= "
            f"{g('rate_compress')} to phi_0 = {g('phi_0')}, then brought to every grid point phi = k phi_step "
            f"(phi_step = {g('phi_step')}) up to phi_max = {g('phi_max')} and back to phi_0 by affine steps, each "
            f"followed by a FIRE 2.0 energy minimisation (converged at max |F_i| <= fire_force_tol = "
            f"{g('fire_force_tol')} x the mean contact force, or no overlap above 1e-9 r_L; at most fire_max_steps = "
            f"{g('fire_max_steps')} steps; contacts: overlaps above 1e-9 r_L); unloading intervals where n_L or n_S "
            f"changes by more than near_change = {g('near_change')} are bisected down to phi_resolution = "
            f"{g('phi_resolution')} (the runs' fine series). Linear spring contacts, kappa = {g('kappa')} (the "
            f"dashpot gamma_n = {g('gamma_n')} and gamma_b = {g('gamma_b')} act in the compression only); dt = "
            f"{g('dt_fraction')} t_c,min is FIRE's initial step (at most 10 dt); rates in phi per unit time {_TIME} "
            "(docs/design.md)."
        )
    return (
        "protocol = dynamic: "
        f"{g('n')} spheres placed at random at phi_ini = {g('phi_ini')} (velocity components uniform in "
        f"[-v_ini, v_ini], v_ini = {g('v_ini')}), compressed isotropically at rate_compress = {g('rate_compress')} "
        f"to phi_0 = {g('phi_0')}, relaxed at fixed "
        f"box until the kinetic energy per particle falls below relax_ke = {g('relax_ke')} (at most relax_max_time "
        f"= {g('relax_max_time')}), loaded at rate_load = "
        f"{g('rate_load')} to phi_max = {g('phi_max')} and unloaded at rate_unload = {g('rate_unload')} back to "
        f"phi_0; observables sampled every phi_step = {g('phi_step')} on both branches. Linear spring-dashpot "
        f"contacts, kappa = {g('kappa')}, gamma_n = {g('gamma_n')}, background damping gamma_b = {g('gamma_b')}, "
        f"dt = {g('dt_fraction')} t_c,min; rates in phi per unit time {_TIME}. Near a transition each grid "
        f"interval is split into refine = {g('refine')} sub-samples (the runs' fine series) and the unloading runs "
        f"adaptive_speedup = {g('adaptive_speedup')} times faster away from transitions (1: fixed rate) "
        "(paper section 2; docs/design.md)."
    )


def _fmt(value) -> str:
    if value == PER_RUN:
        return "its default for each (delta, x_s)"
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:g}"
    return str(value)


def root_attrs(name: str, description: str, params: dict, code_version: str) -> dict:
    """The root group's readable attributes: title, source, protocol, references, comment, shared parameters.

    params : shared_parameters() of the store.
    """
    out = {
        "title": f"granjam sweep {name!r}: jamming of bidisperse frictionless sphere packings over (delta, x_s, seed)",
        "source": f"granjam {code_version}",
        "protocol": protocol_text(params),
        "references": PAPER,
        "comment": (
            "dimensionless units: length r_L (large radius), mass rho r_L^3, stiffness kappa, time "
            f"{_TIME}. Series of runs whose status is not 'done' are not valid: mask them with "
            "ds.where(ds.status == 'done'), or read with sweeps.open_results (which does it from the "
            "runs' status files)."
        ),
    }
    if description:
        out["summary"] = description
    out.update(params)
    out["protocol"] = protocol_text(params)  # the sentence, which names RunParams.protocol, not the bare value
    return out


__all__ = ["PAPER", "COORDINATES", "RUN_COORDINATES", "SERIES", "CONFIGURATIONS", "FINE", "STRUCTURE", "PER_RUN",
           "store_variable_attrs", "shared_parameters", "protocol_text", "root_attrs", "REDUCTIONS", "reduction_attrs",
           "describe_reduction"]
