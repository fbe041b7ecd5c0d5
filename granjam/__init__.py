"""granjam: jamming of bidisperse frictionless granular packings (Petit & Sperl).

granjam.params   run parameters and the model's pure functions
granjam.engine   Numba DEM kernels
granjam.protocol compression -> relaxation -> loading -> unloading driver
granjam.analysis contacts, Q~l, S(q), jamming densities
"""

__version__ = "0.1.0"
