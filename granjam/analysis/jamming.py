"""Jamming densities from n_L(phi) and n_S(phi), bulk modulus, Furnas model (paper section 3).

This docstring is the one statement of the detection rule (the docs and reports point here).

A *step* of a species' contact fraction y = n / share (n_L / (N_L/N), n_S / (N_S/N)) on
the unloading branch is a local maximum of dy/dphi, the derivative taken with the
five-point finite difference (O(dphi^4)) the paper uses, its position refined below the
grid spacing by a parabola through the peak and its two neighbours. A step counts only
when
  - it lies inside the range (not on the first or last two grid points) and dy/dphi > 0;
  - it stands out: dy/dphi >= `peak_ratio` x the background, background = max(median
    |dy/dphi| of the curve, 2q / (3 dphi)), with q = 1 / (particles of the species) when
    the particle number n is given (else 0); 2q / (3 dphi) is the largest five-point
    slope that one particle's change produces, so on a mostly flat curve (median 0) a
    step still needs `peak_ratio` particles at once, and a creep of one particle per
    sample is no step;
  - it carries a real step: y rises by at least max(`min_jump`, `min_particles` x q)
    from `jump_window` below the peak to `jump_window` above it (min_jump = 0.02 alone
    is less than one particle of a species with 30 members);
  - it is distinct from a steeper accepted step: more than the separation threshold
    (below) away from it, with dy/dphi falling below `valley_ratio` x the lower of the two
    peaks somewhere between them (one broad, noisy step is one step).

phi_J^L is the steepest step of n_L. phi_J^S is the step of n_S at the *highest* phi among
the steps that bring at least `min_jump_small` (default 0.2) of the small particles into
contact (the jump test above with min_jump = min_jump_small): below X*_S the small
particles jam inside the large network at a higher density (the paper's second line), and
n_S usually also drops at phi_J^L, often by more (small particles attached to the large
network), so the steepest n_S step alone would hide the second transition. The larger
jump keeps the creep out: above a transition n_S keeps rising as rattlers join, in bumps
of a few particles that pass the tests above (measured: 2-6 % of the small particles per
0.02 of phi at delta = 0.73, X_S = 0.4 and at delta = 0.15, X_S = 0.05, quasi-static and
dynamic; the small particles' own transitions carry 30-90 %), and "the highest step"
would otherwise be the last bump below phi_max. With a single n_S step (one transition)
both rules agree. "No transition found" (found_* False, phi_j_* NaN, a reason) is
returned, never an arbitrary number, when no step of the species passes: at delta = 0.15,
X_S = 0.05, quasi-static, fewer than half of the small particles touch at phi_max = 0.92.

Two transitions: both are found and |phi_J^S - phi_J^L| > max(min_separation, 3 dphi).
The default min_separation = 0.008 is half the smallest separation the paper reports as
two transitions (delta = 0.15, X_S = 0.2: phi_J^L = 0.804, phi_J^S = 0.820), and far above
the scatter of the two peaks when both species jam together (delta = 0.73: one grid point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granjam.analysis.bracket import JAMMED_FRACTION, UNJAMMED_FRACTION, bracket_check
from granjam.params import (  # the Furnas model lives with the run parameters; re-exported
    PHI_MONO,
    furnas_lower,
    furnas_phi_j,
    furnas_second_line,
    furnas_upper,
    furnas_x_star,
)


def _uniform_spacing(phi):
    phi = np.asarray(phi, dtype=np.float64)
    if phi.ndim != 1 or phi.size < 5:
        raise ValueError(f"phi: need a 1-d grid of at least 5 points, got shape {phi.shape}")
    steps = np.diff(phi)
    h = float(np.mean(steps))
    if h == 0.0 or np.max(np.abs(steps - h)) > 1e-6 * abs(h) + 1e-12:
        raise ValueError("phi: the five-point derivative needs a uniform grid")
    return h


def five_point_derivative(phi, y) -> np.ndarray:
    """dy/dphi on a uniform grid, fourth order everywhere (exact for polynomials of degree <= 4).

    Interior: (y[i-2] - 8 y[i-1] + 8 y[i+1] - y[i+2]) / (12 h); the first and last two points
    use the one-sided five-point stencils of the same order.

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) uniform grid, n >= 5, increasing or decreasing (h is signed).
    y : numpy.ndarray
        (n,) values on the grid.

    Returns
    -------
    numpy.ndarray
        (n,) float64 derivative dy/dphi.

    Raises
    ------
    ValueError
        For fewer than 5 points, a non-uniform grid or shapes that differ.
    """
    h = _uniform_spacing(phi)
    y = np.asarray(y, dtype=np.float64)
    if y.shape != np.shape(phi):
        raise ValueError(f"y: expected shape {np.shape(phi)}, got {y.shape}")
    d = np.empty_like(y)
    d[2:-2] = (y[:-4] - 8.0 * y[1:-3] + 8.0 * y[3:-1] - y[4:]) / (12.0 * h)
    d[0] = (-25.0 * y[0] + 48.0 * y[1] - 36.0 * y[2] + 16.0 * y[3] - 3.0 * y[4]) / (12.0 * h)
    d[1] = (-3.0 * y[0] - 10.0 * y[1] + 18.0 * y[2] - 6.0 * y[3] + y[4]) / (12.0 * h)
    d[-1] = (25.0 * y[-1] - 48.0 * y[-2] + 36.0 * y[-3] - 16.0 * y[-4] + 3.0 * y[-5]) / (12.0 * h)
    d[-2] = (3.0 * y[-1] + 10.0 * y[-2] - 18.0 * y[-3] + 6.0 * y[-4] - y[-5]) / (12.0 * h)
    return d


def finite_run(*arrays):
    """Longest contiguous run of samples where every array is finite.

    Parameters
    ----------
    *arrays : numpy.ndarray
        (n,) arrays of one shape.

    Returns
    -------
    slice or None
        The slice of that run, or None when it has fewer than 5 samples.
    """
    mask = np.ones(np.shape(arrays[0]), bool)
    for a in arrays:
        mask &= np.isfinite(np.asarray(a, dtype=np.float64))
    best, best_len, start = None, 0, None
    for k, ok in enumerate(np.append(mask, False)):
        if ok and start is None:
            start = k
        elif not ok and start is not None:
            if k - start > best_len:
                best, best_len = slice(start, k), k - start
            start = None
    return best if best_len >= 5 else None


@dataclass(frozen=True)
class PeakResult:
    """One species' transition, as `find_peak` and `find_steps` return it.

    Attributes
    ----------
    phi_j : float
        Packing fraction of the step (NaN when not found).
    found : bool
        Whether the step passed the module's tests.
    slope : float
        dy/dphi at the peak.
    reason : str
        Why the step was rejected ("" when found).
    """

    phi_j: float
    found: bool
    slope: float
    reason: str


@dataclass(frozen=True)
class JammingDensities:
    """The jamming densities of the large and the small particles of one unloading branch.

    Attributes
    ----------
    phi_j_L, phi_j_S : float
        phi_J^L and phi_J^S, packing fractions (NaN when not found).
    found_L, found_S : bool
        Whether a step of that species passed the module's tests.
    two_transitions : bool
        Both found and |phi_J^S - phi_J^L| > separation_threshold.
    resolution : float
        Grid spacing dphi of the data used.
    separation_threshold : float
        max(min_separation, 3 dphi): the separation above which the two are distinct.
    reason_L, reason_S : str
        Why a species' transition was not found ("" when found).
    """

    phi_j_L: float
    phi_j_S: float
    found_L: bool
    found_S: bool
    two_transitions: bool
    resolution: float
    separation_threshold: float
    reason_L: str = ""
    reason_S: str = ""

    def to_dict(self) -> dict:
        """Return the fields as a dict {name: value}."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _prepare(phi, y):
    sl = finite_run(phi, y)
    if sl is None:
        return None
    phi = np.asarray(phi, dtype=np.float64)[sl]
    y = np.asarray(y, dtype=np.float64)[sl]
    if phi[0] > phi[-1]:  # unloading order: work on increasing phi
        phi, y = phi[::-1], y[::-1]
    h = _uniform_spacing(phi)
    return phi, y, h, five_point_derivative(phi, y)


def _test_step(phi, y, h, d, k, peak_ratio, min_jump, jump_window, quantum, min_particles) -> PeakResult:
    """Apply the module's acceptance tests to the local maximum of dy/dphi at index k."""
    slope = float(d[k])
    if not slope > 0.0:
        return PeakResult(math.nan, False, slope, "n does not increase with phi")
    if k < 2 or k > len(d) - 3:
        return PeakResult(math.nan, False, slope, "maximum slope at the edge of the phi range")
    background = max(float(np.median(np.abs(d))), 2.0 * quantum / (3.0 * h))
    if slope < peak_ratio * background:
        return PeakResult(math.nan, False, slope,
                          f"no peak: max slope < {peak_ratio} x background (median slope, one particle per grid step)")
    w = max(2, int(round(jump_window / h)))
    jump = float(y[min(k + w, len(y) - 1)] - y[max(k - w, 0)])
    need = max(min_jump, min_particles * quantum)
    if jump < need:
        return PeakResult(math.nan, False, slope,
                          f"step {jump:.3g} below max(min_jump, min_particles / count) = {need:.3g}")
    denom = d[k - 1] - 2.0 * d[k] + d[k + 1]
    offset = 0.5 * (d[k - 1] - d[k + 1]) / denom if denom < 0.0 else 0.0
    offset = min(0.5, max(-0.5, offset))
    return PeakResult(float(phi[k] + offset * h), True, slope, "")


def find_peak(phi, y, peak_ratio=3.0, min_jump=0.02, jump_window=0.01, count=None, min_particles=3) -> PeakResult:
    """Find the steepest step of y(phi) (the maximum of dy/dphi) and test it (module docstring).

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) uniform grid of packing fractions, either order.
    y : numpy.ndarray
        (n,) contact fraction of one species on that grid (n / share).
    peak_ratio : float
        Smallest ratio of the peak slope to the background slope (module docstring).
    min_jump : float
        Smallest rise of y across the step.
    jump_window : float
        Half-width in phi of the window over which the rise is measured.
    count : int, optional
        Particles of the species: sets the one-particle quantum 1/count of y (None: 0).
    min_particles : int
        Smallest rise in particles: the rise must also exceed min_particles / count.

    Returns
    -------
    PeakResult
        The step, with found False and a reason when it fails a test.
    """
    prepared = _prepare(phi, y)
    if prepared is None:
        return PeakResult(math.nan, False, math.nan, "fewer than 5 finite contiguous samples")
    phi, y, h, d = prepared
    quantum = 1.0 / count if count else 0.0
    return _test_step(phi, y, h, d, int(np.argmax(d)), peak_ratio, min_jump, jump_window, quantum, min_particles)


def find_steps(phi, y, peak_ratio=3.0, min_jump=0.02, jump_window=0.01, count=None, min_particles=3,
               separation=0.008, valley_ratio=0.5) -> list[PeakResult]:
    """Find every distinct step of y(phi) that passes the module's tests, in increasing phi.

    Candidates are the local maxima of dy/dphi, taken steepest first; one is kept when it
    passes the tests, its jump still passes with the window cut halfway to every step kept
    before (a bump beside a large step does not borrow that step's rise), and it is distinct
    from every step kept before (farther than `separation`, with dy/dphi below
    valley_ratio x the lower peak somewhere between).

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) uniform grid of packing fractions, either order.
    y : numpy.ndarray
        (n,) contact fraction of one species on that grid (n / share).
    peak_ratio : float
        Smallest ratio of the peak slope to the background slope (module docstring).
    min_jump : float
        Smallest rise of y across the step.
    jump_window : float
        Half-width in phi of the window over which the rise is measured.
    count : int, optional
        Particles of the species: sets the one-particle quantum 1/count of y (None: 0).
    min_particles : int
        Smallest rise in particles: the rise must also exceed min_particles / count.
    separation : float
        Steps closer than this in phi are one step.
    valley_ratio : float
        Two steps are distinct only if dy/dphi falls below valley_ratio x the lower peak
        between them.

    Returns
    -------
    list of PeakResult
        The steps kept (all found), in increasing phi; empty without 5 finite samples.
    """
    prepared = _prepare(phi, y)
    if prepared is None:
        return []
    phi, y, h, d = prepared
    quantum = 1.0 / count if count else 0.0
    interior = np.arange(2, len(d) - 2)
    candidates = [k for k in interior if d[k] > 0.0 and d[k] >= d[k - 1] and d[k] >= d[k + 1]]
    candidates.sort(key=lambda k: (-d[k], k))
    kept: list[tuple[int, PeakResult]] = []
    w = max(2, int(round(jump_window / h)))
    need = max(min_jump, min_particles * quantum)
    for k in candidates:
        result = _test_step(phi, y, h, d, k, peak_ratio, min_jump, jump_window, quantum, min_particles)
        if not result.found:
            continue
        # the jump of a step near a steeper one is its own: its window stops halfway to the other
        lo, hi = max(k - w, 0), min(k + w, len(y) - 1)
        for k_other, _ in kept:
            if k_other < k:
                lo = max(lo, (k + k_other + 1) // 2)
            else:
                hi = min(hi, (k + k_other) // 2)
        if float(y[hi] - y[lo]) < need:
            continue
        distinct = True
        for k_other, other in kept:
            a, b = sorted((k, k_other))
            valley = float(np.min(d[a:b + 1]))
            if abs(result.phi_j - other.phi_j) <= separation or valley >= valley_ratio * min(d[k], d[k_other]):
                distinct = False
                break
        if distinct:
            kept.append((k, result))
    return [r for _, r in sorted(kept, key=lambda item: item[0])]


def find_phi_j(phi, n_large, n_small, peak_ratio=3.0, min_jump=0.02, jump_window=0.01,
               min_separation=0.008, share_large=1.0, share_small=1.0, n=None, min_particles=3,
               valley_ratio=0.5, min_jump_small=0.2) -> JammingDensities:
    """Jamming densities phi_J^L and phi_J^S from the unloading branch (paper section 3).

    The rules are the module docstring's. min_jump applies to n / share, the fraction of
    that species in contact: at delta = 0.15, X_S = 0.4 the large particles are 0.5 % of N,
    so n_L itself never rises by more than 0.005.

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) uniform grid of packing fractions (either order).
    n_large, n_small : numpy.ndarray
        (n,) fractions n_L = N^c_L / N and n_S = N^c_S / N; NaN outside the run's range
        is dropped (the longest finite contiguous part is used).
    peak_ratio : float
        A step's dy/dphi must be at least this multiple of the background.
    min_jump : float
        Least rise of n / share across the step.
    jump_window : float
        Half-width in phi of the window over which the rise is taken.
    min_separation : float
        Least |phi_J^S - phi_J^L| of two transitions (and at least 3 dphi).
    share_large, share_small : float
        N_L / N and N_S / N, in (0, 1].
    n : int or None
        Total particle number N; with it each species' count round(share N) sets the
        one-particle floor of the tests.
    min_particles : int
        Least rise of a step, in particles of the species.
    valley_ratio : float
        Two steps are distinct only when dy/dphi falls below this multiple of the lower
        peak between them.
    min_jump_small : float
        Least rise of n_S / share of the step taken as phi_J^S (its highest-phi step).

    Returns
    -------
    JammingDensities
        phi_J^L, phi_J^S, whether each was found, and whether they are two transitions.

    Raises
    ------
    ValueError
        For shapes that differ, shares outside (0, 1], n < 1 or a non-uniform grid.
    """
    phi = np.asarray(phi, dtype=np.float64)
    for name, arr in (("n_large", n_large), ("n_small", n_small)):
        if np.shape(arr) != phi.shape:
            raise ValueError(f"{name}: expected shape {phi.shape}, got {np.shape(arr)}")
    for name, share in (("share_large", share_large), ("share_small", share_small)):
        if not 0.0 < share <= 1.0:
            raise ValueError(f"{name}: must be in (0, 1], got {share}")
    if n is not None and not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n: must be a particle number >= 1, got {n!r}")
    count_l = max(1, int(round(share_large * n))) if n is not None else None
    count_s = max(1, int(round(share_small * n))) if n is not None else None
    sl = finite_run(phi)
    resolution = abs(_uniform_spacing(phi[sl])) if sl is not None else math.nan
    threshold = max(min_separation, 3.0 * resolution) if sl is not None else min_separation
    y_l = np.asarray(n_large, dtype=np.float64) / share_large
    y_s = np.asarray(n_small, dtype=np.float64) / share_small
    large = find_peak(phi, y_l, peak_ratio, min_jump, jump_window, count_l, min_particles)
    jump_s = max(min_jump, min_jump_small)
    steps = find_steps(phi, y_s, peak_ratio, jump_s, jump_window, count_s, min_particles, threshold, valley_ratio)
    small = steps[-1] if steps else find_peak(phi, y_s, peak_ratio, jump_s, jump_window, count_s, min_particles)
    two = bool(large.found and small.found and abs(small.phi_j - large.phi_j) > threshold)
    return JammingDensities(large.phi_j, small.phi_j, large.found, small.found, two, resolution, threshold,
                            large.reason, small.reason)


def sharpest_step(phi, y, around: float, window: float, min_rise: float = 0.0) -> tuple[float, float]:
    """Locate a step finer than the grid: the largest rise of y between consecutive samples.

    Parameters
    ----------
    phi, y : numpy.ndarray
        (n,) samples in any order, not necessarily uniform (e.g. a run's `fine` series,
        sub-sampled near transitions).
    around : float
        Packing fraction the step is looked for near.
    window : float
        Only samples with |phi - around| <= window are used.
    min_rise : float
        Smallest rise of y between two samples that counts as a step.

    Returns
    -------
    phi_step : float
        phi at the middle of the sharpest rise (NaN when fewer than two samples fall in
        the window or y nowhere rises there by more than min_rise).
    spacing : float
        Spacing in phi of those two samples (the resolution; NaN as phi_step).
    """
    phi = np.asarray(phi, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    keep = np.isfinite(phi) & np.isfinite(y) & (np.abs(phi - around) <= window)
    phi, y = phi[keep], y[keep]
    if phi.size < 2:
        return math.nan, math.nan
    order = np.argsort(phi, kind="stable")
    phi, y = phi[order], y[order]
    rise = np.diff(y)
    k = int(np.argmax(rise))
    if not rise[k] > min_rise:
        return math.nan, math.nan
    return float(0.5 * (phi[k] + phi[k + 1])), float(phi[k + 1] - phi[k])


def bulk_modulus(phi, pressure) -> np.ndarray:
    """Bulk modulus K = phi dP/dphi along one branch (five-point derivative).

    Parameters
    ----------
    phi : numpy.ndarray
        (n,) uniform grid of packing fractions.
    pressure : numpy.ndarray
        (n,) pressure in kappa / r_L.

    Returns
    -------
    numpy.ndarray
        (n,) float64 K in kappa / r_L; NaN outside the longest finite contiguous part (and
        everywhere when it has fewer than 5 points).

    Raises
    ------
    ValueError
        For shapes that differ or a non-uniform grid.
    """
    phi = np.asarray(phi, dtype=np.float64)
    pressure = np.asarray(pressure, dtype=np.float64)
    if pressure.shape != phi.shape:
        raise ValueError(f"pressure: expected shape {phi.shape}, got {pressure.shape}")
    out = np.full(phi.shape, np.nan)
    sl = finite_run(phi, pressure)
    if sl is not None:
        out[sl] = phi[sl] * five_point_derivative(phi[sl], pressure[sl])
    return out


__all__ = [
    "five_point_derivative", "finite_run", "PeakResult", "JammingDensities", "find_peak", "find_steps", "find_phi_j",
    "sharpest_step", "bracket_check", "JAMMED_FRACTION", "UNJAMMED_FRACTION",
    "bulk_modulus", "PHI_MONO", "furnas_x_star", "furnas_lower", "furnas_upper", "furnas_phi_j",
    "furnas_second_line",
]
