"""fe2-dolfinx: an FE² (two-scale finite element) solver for fibril-network materials.

The package has two worlds kept apart:

* :mod:`fe2_dolfinx.micro` -- numpy/scipy only: fibril networks, fibril laws, network
  equilibrium, averaging, and the batch-first micro-model protocol.
* :mod:`fe2_dolfinx.macro` -- dolfinx/ufl/petsc4py/mpi4py: quadrature fields, the UFL weak
  form, SNES, MPI, and the trial/commit life cycle of micro state.

Importing this package does not import :mod:`fe2_dolfinx.macro` (nor dolfinx).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
