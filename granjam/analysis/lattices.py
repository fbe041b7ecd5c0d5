"""Perfect lattices as packings, so that users and tests build the same reference systems.

Every generator returns a `Lattice` whose nearest shell is in contact: the nearest-neighbour
distance is (r_i + r_j)(1 - compression), so those pairs overlap by a relative
`compression` (default 1e-3) and the next shell is far from contact. FCC, BCC, simple
cubic and CsCl fill a periodic cubic box with whole conventional cells (every particle
has the same surroundings, `bulk` is all True). HCP cannot fill a cubic box, so `hcp`
builds a finite block in a padded box, and `bulk` marks the particles whose 12-neighbour
shell is complete.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granjam.params import LARGE, SMALL

#: size ratio at which a small sphere touches the 8 large spheres of a cube of edge 2 r_L
CSCL_DELTA = math.sqrt(3.0) - 1.0


@dataclass(frozen=True)
class Lattice:
    """A reference packing built by one of the generators of this module.

    Attributes
    ----------
    pos : numpy.ndarray
        (N, 3) float64 sphere centres in r_L, inside [0, box).
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    box : float
        Edge of the cubic periodic box in r_L.
    bulk : numpy.ndarray
        (N,) bool, True where the sphere's nearest shell is complete.
    name : str
        Lattice name ("fcc", "bcc", "sc", "cscl", "cube_with_centre", "hcp").
    """

    pos: np.ndarray
    radius: np.ndarray
    species: np.ndarray
    box: float
    bulk: np.ndarray
    name: str

    @property
    def n(self) -> int:
        """Number of spheres N."""
        return int(self.pos.shape[0])


def _check(n_cells, compression, minimum=1):
    if int(n_cells) != n_cells or n_cells < minimum:
        raise ValueError(f"n_cells: must be an integer >= {minimum}, got {n_cells}")
    if not 0.0 < compression < 0.05:
        raise ValueError(f"compression: must be in (0, 0.05) so that only the nearest shell touches, got {compression}")
    return int(n_cells)


def _periodic(basis, a, n_cells, radius, species, name):
    cells = np.stack(np.meshgrid(*(np.arange(n_cells),) * 3, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    pos = ((cells + np.asarray(basis)[None, :, :]) * a).reshape(-1, 3)
    n_basis = len(basis)
    radius = np.tile(np.asarray(radius, np.float64), n_cells**3)
    species = np.tile(np.asarray(species, np.int8), n_cells**3)
    box = float(a * n_cells)
    assert pos.shape[0] == n_basis * n_cells**3
    return Lattice(pos, radius, species, box, np.ones(pos.shape[0], bool), name)


def fcc(n_cells: int = 3, compression: float = 1e-3, radius: float = 1.0) -> Lattice:
    """Build face-centred cubic: 4 n_cells^3 spheres, 12 contacts each (periodic).

    Parameters
    ----------
    n_cells : int
        Conventional cells per box edge (>= 2).
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    radius : float
        Sphere radius in r_L.

    Returns
    -------
    Lattice
        The packing.
    """
    n_cells = _check(n_cells, compression, 2)
    a = 2.0 * radius * (1.0 - compression) * math.sqrt(2.0)
    basis = [(0, 0, 0), (0.5, 0.5, 0), (0.5, 0, 0.5), (0, 0.5, 0.5)]
    return _periodic(basis, a, n_cells, [radius] * 4, [LARGE] * 4, "fcc")


def bcc(n_cells: int = 3, compression: float = 1e-3, radius: float = 1.0) -> Lattice:
    """Build body-centred cubic: 2 n_cells^3 spheres, 8 contacts each (periodic).

    The 6 second neighbours at 2/sqrt(3) of the contact distance stay apart.

    Parameters
    ----------
    n_cells : int
        Conventional cells per box edge (>= 3).
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    radius : float
        Sphere radius in r_L.

    Returns
    -------
    Lattice
        The packing.
    """
    n_cells = _check(n_cells, compression, 3)
    a = 2.0 * radius * (1.0 - compression) * 2.0 / math.sqrt(3.0)
    return _periodic([(0, 0, 0), (0.5, 0.5, 0.5)], a, n_cells, [radius] * 2, [LARGE] * 2, "bcc")


def simple_cubic(n_cells: int = 3, compression: float = 1e-3, radius: float = 1.0) -> Lattice:
    """Build simple cubic: n_cells^3 spheres, 6 contacts each (periodic).

    Parameters
    ----------
    n_cells : int
        Conventional cells per box edge (>= 3).
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    radius : float
        Sphere radius in r_L.

    Returns
    -------
    Lattice
        The packing.
    """
    n_cells = _check(n_cells, compression, 3)
    a = 2.0 * radius * (1.0 - compression)
    return _periodic([(0, 0, 0)], a, n_cells, [radius], [LARGE], "sc")


def cscl(n_cells: int = 3, compression: float = 1e-3, delta: float = CSCL_DELTA) -> Lattice:
    """Build a CsCl-like binary crystal (periodic, N = 2 n_cells^3).

    Large spheres sit on a simple cubic lattice of edge 2(1 - compression) (6 LL contacts
    each) and a small sphere of radius delta at every cube centre. At delta = sqrt(3) - 1
    every small sphere overlaps its 8 large corners (and every large one its 8 small
    neighbours).

    Parameters
    ----------
    n_cells : int
        Conventional cells per box edge (>= 3).
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    delta : float
        Radius of the small sphere(s) in r_L, in (0, 1] (the large ones have radius 1).

    Returns
    -------
    Lattice
        The packing.
    """
    n_cells = _check(n_cells, compression, 3)
    a = 2.0 * (1.0 - compression)
    if not 0.0 < delta <= 1.0:
        raise ValueError(f"delta: must be in (0, 1], got {delta}")
    return _periodic([(0, 0, 0), (0.5, 0.5, 0.5)], a, n_cells, [1.0, delta], [LARGE, SMALL], "cscl")


def cube_with_centre(compression: float = 1e-3, delta: float = CSCL_DELTA) -> Lattice:
    """Build a small sphere (index 8) at the centre of a cube of 8 large ones, alone in a padded box.

    The cube edge is 2(1 - compression); the small sphere's 8 contacts point to the cube
    corners; each large sphere touches 3 large ones and the small one.

    Parameters
    ----------
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    delta : float
        Radius of the small sphere(s) in r_L, in (0, 1] (the large ones have radius 1).

    Returns
    -------
    Lattice
        The packing.
    """
    _check(1, compression)
    a = 2.0 * (1.0 - compression)
    corners = np.array([(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64) * a
    centre = np.full((1, 3), 0.5 * a)
    box = 4.0 * a + 8.0
    pos = np.concatenate([corners, centre]) + 0.5 * box - 0.5 * a
    radius = np.array([1.0] * 8 + [delta])
    species = np.array([LARGE] * 8 + [SMALL], np.int8)
    bulk = np.array([False] * 8 + [True])
    return Lattice(pos, radius, species, float(box), bulk, "cube_with_centre")


def hcp(n_cells: int = 3, compression: float = 1e-3, radius: float = 1.0) -> Lattice:
    """Build hexagonal close packed (ideal c/a = sqrt(8/3)) as a finite block in a padded box.

    The block has n_cells^3 orthorhombic 4-sphere cells (HCP does not tile a cube); `bulk`
    marks the spheres with their complete 12-neighbour shell.

    Parameters
    ----------
    n_cells : int
        Conventional cells per box edge (>= 3).
    compression : float
        Relative overlap of nearest neighbours, in (0, 0.05).
    radius : float
        Sphere radius in r_L.

    Returns
    -------
    Lattice
        The packing.
    """
    n_cells = _check(n_cells, compression, 3)
    d = 2.0 * radius * (1.0 - compression)
    cell = np.array([d, d * math.sqrt(3.0), d * math.sqrt(8.0 / 3.0)])
    basis = np.array([(0, 0, 0), (0.5, 0.5, 0), (0.5, 5.0 / 6.0, 0.5), (0, 1.0 / 3.0, 0.5)])
    cells = np.stack(np.meshgrid(*(np.arange(n_cells),) * 3, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    pos = ((cells + basis[None]) * cell).reshape(-1, 3)
    extent = pos.max(axis=0) - pos.min(axis=0)
    box = float(extent.max() + 4.0 * d + 4.0 * radius)
    pos = pos - pos.min(axis=0) + 0.5 * (box - extent)
    # complete shell: 12 neighbours within 1.01 d
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.sqrt((diff**2).sum(-1))
    n_near = ((dist > 0) & (dist < 1.01 * d)).sum(axis=1)
    bulk = n_near == 12
    n = pos.shape[0]
    return Lattice(pos, np.full(n, radius), np.full(n, LARGE, np.int8), box, bulk, "hcp")


__all__ = ["CSCL_DELTA", "Lattice", "fcc", "bcc", "simple_cubic", "cscl", "cube_with_centre", "hcp"]
