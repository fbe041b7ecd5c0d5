"""`python -m sweeps.report STORE [--out DIR]`: the paper's tables and figures from a study store.

`write_report(store_path, out_dir=None)` reads the store (sweeps.open_results, the kept
configurations and the run records), computes the reductions of sweeps.reductions,
writes them back into the store (<store>/reductions/jamming.<token>.zarr and
q_tilde.<token>.zarr, the current ones named by jamming.json and q_tilde.json, outside the
store's Zarr hierarchy) and writes into OUT (default: a folder
"<store name without .zarr>-report" beside the store):

    report.md            the index: spec, code version, compute cost, run status, tables,
                         embedded figures
    jamming.csv/.md      phi_J^L, phi_J^S per (delta, x_s): mean, std, seeds; two transitions
    jamming_runs.csv     the same per run
    x_star.csv           X*_S and X°_S per delta
    q_tilde.csv/.md      partial Q~l at phi_J (and at the second transition): mean, std, seeds
    q_tilde_runs.csv     the same per run
    report.json          the store's path, run parameters, code version and cell notes: with
                         jamming.csv, a source for a combined diagram once the store is gone
    figures/*.png        Figs. 3, 4, 5, 6, 7-9, 10-11 (P(Q~6) and packing views), 13-14 of the paper
                         and the bulk modulus

Runs that are not done are NaN in every reduction and shown as "missing" (with the count
of done seeds per cell), never as zeros; failed runs are listed with their reason.
S(q) (about 1 s per configuration at N = 6000) is computed only for the chosen size
ratios (default: the store's delta nearest to 0.15 and nearest to 0.73, the paper's),
for at most `max_x_s` X_S values each and one seed (the lowest done seed of the cell);
P(Q~6) pools every done seed.

Modules: tables (Markdown and CSV), figures (the paper's figures), views (pictures of
kept packings), plotting (matplotlib helpers), data (kept configurations and fine series
of done runs), provenance (compute cost, code versions), build (write_report and the
index), cli (the command line).
"""

from sweeps.report.build import default_out_dir, write_report
from sweeps.report.cli import main
from sweeps.report.data import KeptConfigurations, done_seeds, load_fine
from sweeps.report.figures import MAX_X_S, PAPER_SQ_DELTAS, Figure, chosen_deltas, pick_x_s
from sweeps.report.tables import fmt_stat, jamming_table, md_table, q_all_table, q_table, x_star_table

__all__ = [
    "default_out_dir", "write_report", "main", "KeptConfigurations", "done_seeds", "load_fine", "MAX_X_S",
    "PAPER_SQ_DELTAS", "Figure", "chosen_deltas", "pick_x_s", "fmt_stat", "jamming_table", "md_table", "q_all_table",
    "q_table", "x_star_table",
]
