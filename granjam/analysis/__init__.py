"""Packing analysis: contacts, rattlers, n_L/n_S, Q~_l (paper eq. 3), S(q) (eq. 2), phi_J.

Modules: contacts (find_contacts, contact_summary, backbone), order (q_tilde, particle_q,
Steinhardt, q6_histograms), structure (structure_factors), jamming (five_point_derivative,
find_phi_j, bulk_modulus, Furnas model), bracket (does a branch bracket its transitions),
lattices (reference crystals).
"""

from granjam.analysis.contacts import SUMMARY_KEYS, backbone, contact_summary, contacts_per_particle, find_contacts
from granjam.analysis.jamming import JammingDensities, bulk_modulus, find_phi_j, five_point_derivative
from granjam.analysis.order import CONFIGS, ELLS, Steinhardt, particle_q, q6_histograms, q_tilde
from granjam.analysis.structure import StructureFactors, structure_factors

__all__ = [
    "SUMMARY_KEYS", "backbone", "contact_summary", "contacts_per_particle", "find_contacts",
    "JammingDensities", "bulk_modulus", "find_phi_j", "five_point_derivative",
    "CONFIGS", "ELLS", "Steinhardt", "particle_q", "q6_histograms", "q_tilde",
    "StructureFactors", "structure_factors",
]
