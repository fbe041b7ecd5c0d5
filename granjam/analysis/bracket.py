"""Does an unloading branch bracket its jamming transitions? (docs/design.md "Jamming diagram").

A run's phi range brackets its transitions when the unloading branch starts jammed and
ends unjammed; otherwise its phi_J may lie outside the range and "not found" means "not
bracketed". `granjam.analysis.jamming` re-exports this module's names.
"""

from __future__ import annotations

import numpy as np

#: a species counts as jammed at a sample with at least this fraction of it in contact ...
JAMMED_FRACTION = 0.5
#: ... and as unjammed with at most this fraction (the prescan's thresholds, docs/design.md)
UNJAMMED_FRACTION = 0.1


def bracket_check(phi, n_large, n_small, share_large: float, share_small: float) -> dict:
    """Check whether an unloading branch brackets its transitions (docs/design.md "Jamming diagram").

    The branch starts jammed when at its highest phi every species present has at least
    JAMMED_FRACTION of its particles in contact, and ends unjammed when at its lowest phi
    every one has at most UNJAMMED_FRACTION. NaN samples are dropped.

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) grid of packing fractions, either order.
    n_large, n_small : numpy.ndarray
        (n,) fractions of all N particles that are large / small and in contact.
    share_large, share_small : float
        N_L / N and N_S / N; a species with share 0 is absent and not checked.

    Returns
    -------
    dict
        {"brackets", "starts_jammed", "ends_unjammed": bool, "fraction_top",
        "fraction_bottom": {"L", "S": fraction of the species in contact}, "reason": str}
        (reason "" when it brackets).
    """
    phi = np.asarray(phi, dtype=np.float64)
    values = {"L": (np.asarray(n_large, dtype=np.float64), share_large),
              "S": (np.asarray(n_small, dtype=np.float64), share_small)}
    finite = np.isfinite(phi)
    for arr, share in values.values():
        if share > 0.0:
            finite &= np.isfinite(arr)
    if finite.sum() < 2:
        return {"brackets": False, "starts_jammed": False, "ends_unjammed": False, "fraction_top": {},
                "fraction_bottom": {}, "reason": "fewer than 2 finite unloading samples"}
    idx = np.flatnonzero(finite)
    top, bottom = idx[np.argmax(phi[idx])], idx[np.argmin(phi[idx])]
    frac_top = {k: float(a[top] / s) for k, (a, s) in values.items() if s > 0.0}
    frac_bottom = {k: float(a[bottom] / s) for k, (a, s) in values.items() if s > 0.0}
    starts = all(f >= JAMMED_FRACTION for f in frac_top.values())
    ends = all(f <= UNJAMMED_FRACTION for f in frac_bottom.values())
    reasons = []
    if not starts:
        low = ", ".join(f"{k} {100 * f:.0f} %" for k, f in frac_top.items() if f < JAMMED_FRACTION)
        reasons.append(f"not jammed at phi_max = {phi[top]:.4g} (in contact: {low}; raise phi_max)")
    if not ends:
        high = ", ".join(f"{k} {100 * f:.0f} %" for k, f in frac_bottom.items() if f > UNJAMMED_FRACTION)
        reasons.append(f"still jammed at phi_0 = {phi[bottom]:.4g} (in contact: {high}; lower phi_0)")
    return {"brackets": starts and ends, "starts_jammed": starts, "ends_unjammed": ends, "fraction_top": frac_top,
            "fraction_bottom": frac_bottom, "reason": "; ".join(reasons)}


__all__ = ["JAMMED_FRACTION", "UNJAMMED_FRACTION", "bracket_check"]
