"""Jamming densities from n_L(phi) and n_S(phi), bulk modulus, Furnas model (paper section 3).

phi_J of each species is the maximum of dn/dphi on the unloading branch, the derivative
taken with the five-point finite difference (O(dphi^4)) the paper uses, the maximum
refined below the grid spacing by a parabola through the peak and its two neighbours.

"No transition found" (found_* False, phi_j_* NaN) is returned, never an arbitrary
number, when the maximum of dn/dphi
  - lies on the first or last two grid points (the step is not inside the range), or
  - does not stand out: below `peak_ratio` times the median |dn/dphi| of the curve
    (a smooth ramp or noise), or
  - carries too small a step: n rises by less than `min_jump` across the peak
    (from `jump_window` below it to `jump_window` above it), or dn/dphi <= 0.

Two transitions: both are found and |phi_J^S - phi_J^L| > max(min_separation, 3 dphi).
The default min_separation = 0.008 is half the smallest separation the paper reports as
two transitions (delta = 0.15, X_S = 0.2: phi_J^L = 0.804, phi_J^S = 0.820), and far above
the scatter of the two peaks when both species jam together (delta = 0.73: one grid point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granjam.params import (  # the Furnas model lives with the run parameters; re-exported
    PHI_MONO, furnas_lower, furnas_phi_j, furnas_second_line, furnas_upper, furnas_x_star,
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

    Interior: (y[i-2] - 8 y[i-1] + 8 y[i+1] - y[i+2]) / (12 h); the first and last two
    points use the one-sided five-point stencils of the same order. phi, y : (n,), n >= 5;
    phi may be increasing or decreasing (h is signed).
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
    """Slice of the longest contiguous run where every array is finite (None if < 5 points)."""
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
    """One species' transition: phi_j (NaN when not found), found, slope (dn/dphi at the peak)."""

    phi_j: float
    found: bool
    slope: float
    reason: str


@dataclass(frozen=True)
class JammingDensities:
    """phi_J of large and small particles from the unloading branch (NaN when not found).

    two_transitions: both found and separated by more than `separation_threshold`;
    resolution: grid spacing dphi of the data used.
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
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def find_peak(phi, y, peak_ratio=3.0, min_jump=0.02, jump_window=0.01) -> PeakResult:
    """phi at the maximum of dy/dphi with parabolic sub-grid refinement (see module rules)."""
    sl = finite_run(phi, y)
    if sl is None:
        return PeakResult(math.nan, False, math.nan, "fewer than 5 finite contiguous samples")
    phi = np.asarray(phi, dtype=np.float64)[sl]
    y = np.asarray(y, dtype=np.float64)[sl]
    if phi[0] > phi[-1]:  # unloading order: work on increasing phi
        phi, y = phi[::-1], y[::-1]
    h = _uniform_spacing(phi)
    d = five_point_derivative(phi, y)
    k = int(np.argmax(d))
    slope = float(d[k])
    if not slope > 0.0:
        return PeakResult(math.nan, False, slope, "n does not increase with phi")
    if k < 2 or k > len(d) - 3:
        return PeakResult(math.nan, False, slope, "maximum slope at the edge of the phi range")
    background = float(np.median(np.abs(d)))
    if slope < peak_ratio * background:
        return PeakResult(math.nan, False, slope, f"no peak: max slope < {peak_ratio} x median slope")
    w = max(2, int(round(jump_window / h)))
    jump = float(y[min(k + w, len(y) - 1)] - y[max(k - w, 0)])
    if jump < min_jump:
        return PeakResult(math.nan, False, slope, f"step {jump:.3g} below min_jump = {min_jump}")
    denom = d[k - 1] - 2.0 * d[k] + d[k + 1]
    offset = 0.5 * (d[k - 1] - d[k + 1]) / denom if denom < 0.0 else 0.0
    offset = min(0.5, max(-0.5, offset))
    return PeakResult(float(phi[k] + offset * h), True, slope, "")


def find_phi_j(phi, n_large, n_small, peak_ratio=3.0, min_jump=0.02, jump_window=0.01,
               min_separation=0.008, share_large=1.0, share_small=1.0) -> JammingDensities:
    """Jamming densities phi_J^L and phi_J^S from the unloading branch (paper section 3).

    phi : (n,) uniform grid of packing fractions (either order); n_large, n_small : (n,)
    fractions n_L = N^c_L / N and n_S = N^c_S / N; NaN outside the run's range is
    dropped (the longest finite contiguous part is used). Rules: module docstring.
    share_large, share_small : N_L / N and N_S / N. min_jump applies to n / share, the
    fraction of that species in contact: at delta = 0.15, X_S = 0.4 the large particles
    are 0.5 % of N, so n_L itself never rises by more than 0.005.
    """
    phi = np.asarray(phi, dtype=np.float64)
    for name, arr in (("n_large", n_large), ("n_small", n_small)):
        if np.shape(arr) != phi.shape:
            raise ValueError(f"{name}: expected shape {phi.shape}, got {np.shape(arr)}")
    for name, share in (("share_large", share_large), ("share_small", share_small)):
        if not 0.0 < share <= 1.0:
            raise ValueError(f"{name}: must be in (0, 1], got {share}")
    large = find_peak(phi, np.asarray(n_large, dtype=np.float64) / share_large, peak_ratio, min_jump, jump_window)
    small = find_peak(phi, np.asarray(n_small, dtype=np.float64) / share_small, peak_ratio, min_jump, jump_window)
    sl = finite_run(phi)
    resolution = abs(_uniform_spacing(phi[sl])) if sl is not None else math.nan
    threshold = max(min_separation, 3.0 * resolution) if sl is not None else min_separation
    two = bool(large.found and small.found and abs(small.phi_j - large.phi_j) > threshold)
    return JammingDensities(large.phi_j, small.phi_j, large.found, small.found, two, resolution, threshold,
                            large.reason, small.reason)


def sharpest_step(phi, y, around: float, window: float) -> tuple[float, float]:
    """Locate a step finer than the grid: the largest rise of y between consecutive samples.

    phi, y : (n,) samples in any order, not necessarily uniform (e.g. a run's `fine`
    series, sub-sampled near transitions). Only samples within `window` of `around` are
    used. Returns (phi at the middle of the sharpest rise, spacing of those two samples),
    or (NaN, NaN) when fewer than two samples fall in the window.
    """
    phi = np.asarray(phi, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    keep = np.isfinite(phi) & np.isfinite(y) & (np.abs(phi - around) <= window)
    phi, y = phi[keep], y[keep]
    if phi.size < 2:
        return math.nan, math.nan
    order = np.argsort(phi, kind="stable")
    phi, y = phi[order], y[order]
    k = int(np.argmax(np.diff(y)))
    return float(0.5 * (phi[k] + phi[k + 1])), float(phi[k + 1] - phi[k])


def bulk_modulus(phi, pressure) -> np.ndarray:
    """Bulk modulus K = phi dP/dphi along one branch (five-point derivative).

    phi : (n,) uniform grid; pressure : (n,) in kappa / r_L units. NaN outside the longest
    finite contiguous part (and everywhere if it has fewer than 5 points).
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
    "five_point_derivative", "finite_run", "PeakResult", "JammingDensities", "find_peak", "find_phi_j",
    "bulk_modulus", "PHI_MONO", "furnas_x_star", "furnas_lower", "furnas_upper", "furnas_phi_j",
    "furnas_second_line",
]
