"""The only module that knows dolfinx-0.5.2-specific calls.

Everything version-dependent in the macro package goes through here, so a move to dolfinx 0.9
(Debian 13) is a change in this file only. The 0.9 spelling of each call is noted beside it
(from ``shared/notes/dolfinx-0.5.2.md`` §8).
"""
from __future__ import annotations

import logging

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fpetsc
from dolfinx.io import XDMFFile
from petsc4py import PETSc

log = logging.getLogger(__name__)

__all__ = ["quadrature_element", "quadrature_space", "vector_space", "dg0_space", "form",
           "expression", "eval_expression", "petsc_vec", "set_bc", "fix_coordinate_element",
           "read_gmsh", "XDMFFile", "create_rectangle", "make_quadrature", "apply_lifting", "quiet_jit_logging", "PETSc", "fpetsc"]


def quadrature_element(cell, degree: int, dim: int):
    """A ufl quadrature element with ``dim`` components (dim = 1: scalar).

    0.9: ``basix.ufl.quadrature_element(cell_name, value_shape=(dim,), scheme="default",
    degree=degree)``. Rank > 2 tensor quadrature elements fail in 0.5.2 (notes §1), hence the
    flat vectors.
    """
    if dim == 1:
        return ufl.FiniteElement("Quadrature", cell, degree, quad_scheme="default")
    return ufl.VectorElement("Quadrature", cell, degree, dim=dim, quad_scheme="default")


def quadrature_space(msh, degree: int, dim: int):
    """Quadrature function space of value size ``dim``. Collective (JIT)."""
    return fem.FunctionSpace(msh, quadrature_element(msh.ufl_cell(), degree, dim))


def vector_space(msh, degree: int = 1):
    """Continuous Lagrange vector space (the displacement space). Collective.

    0.9: ``fem.functionspace(msh, ("Lagrange", degree, (2,)))``.
    """
    return fem.VectorFunctionSpace(msh, ("Lagrange", degree))


def dg0_space(msh, shape: tuple = ()):
    """Cell-wise constant space of value ``shape`` ((): scalar, (d,): vector, (2, 2): tensor).
    Collective.

    0.9: ``fem.functionspace(msh, ("DG", 0, shape))``.
    """
    shape = tuple(shape)
    if shape in ((), (1,)):
        return fem.FunctionSpace(msh, ("DG", 0))
    if len(shape) == 1:
        return fem.VectorFunctionSpace(msh, ("DG", 0), dim=shape[0])
    if shape == (2, 2):
        return fem.TensorFunctionSpace(msh, ("DG", 0), shape=shape)
    return fem.VectorFunctionSpace(msh, ("DG", 0), dim=int(np.prod(shape)))


def cell_dofs(V) -> np.ndarray:
    """The flat cell-to-dof (block) map of ``V``: (num cells * dofs per cell,).

    0.9: ``V.dofmap.list`` is already a 2-D array (``.reshape(-1)``).
    """
    return V.dofmap.list.array


def max_cells_per_dof(V, comm) -> int:
    """The largest number of cells that share one owned dof of ``V`` (over all ranks; ghost
    cells count, so a dof on a partition border sees all its cells). Collective.

    0.9: ``V.dofmap.list`` is a 2-D array and ``index_map.size_local`` is unchanged.
    """
    from mpi4py import MPI
    dofs = V.dofmap.list.array
    n_own = V.dofmap.index_map.size_local
    counts = np.bincount(dofs, minlength=n_own)[:n_own]
    return int(comm.allreduce(int(counts.max(initial=0)), op=MPI.MAX))


def residual_support_factor(V, nq: int, comm) -> float:
    """n_v · m of the residual bound (docs/theory.md §10): dofs per cell of ``V`` (block) times
    the most Gauss points in one dof's support (``nq`` per cell). Collective."""
    n_v = V.dofmap.dof_layout.num_dofs
    return float(n_v * nq * max_cells_per_dof(V, comm))


def form(expr, jit_params: dict | None = None):
    """Compile a UFL form. Collective (rank 0 compiles, the others wait).

    0.9: ``fem.form(expr, jit_options=...)``.
    """
    return fem.form(expr, jit_params=jit_params or {})


def expression(expr, points: np.ndarray, jit_params: dict | None = None):
    """A compiled expression evaluated at reference ``points``. Collective (JIT).

    0.9: ``fem.Expression(expr, X, jit_options=...)``.
    """
    return fem.Expression(expr, points, jit_params=jit_params or {})


def eval_expression(expr, msh, cells: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Evaluate a compiled expression on ``cells``: (len(cells), nq * value_size). Not collective.

    0.9: ``expr.eval(msh, cells, values)``.
    """
    cells = np.ascontiguousarray(cells, dtype=np.int32)
    if out is None:
        return expr.eval(cells)
    expr.eval(cells, out)
    return out


def petsc_vec(u) -> PETSc.Vec:
    """The PETSc vector wrapping a Function's dofs. 0.9: ``u.x.petsc_vec``."""
    return u.vector


def set_bc(b, bcs, x0=None, scale: float = 1.0) -> None:
    """``b[bc dofs] = scale (g - x0)``. 0.9: keyword ``alpha=`` instead of ``scale=``."""
    fpetsc.set_bc(b, bcs, x0, scale)


def make_quadrature(msh, degree: int):
    """Reference points (nq, 2) and weights (nq,) of the default rule FFCx uses on this cell.

    0.9: ``basix.make_quadrature(cell, degree)`` keeps this order of arguments but takes the
    cell type as ``basix.CellType`` (unchanged) and returns the same (points, weights).
    """
    import basix
    name = msh.topology.cell_name()
    X, W = basix.make_quadrature(getattr(basix.CellType, name), degree)
    return np.asarray(X, dtype=float), np.asarray(W, dtype=float)


def apply_lifting(b, forms, bcs, x0, scale: float = 1.0) -> None:
    """``b -= scale A_j (g_j - x0_j)`` (the Dirichlet lifting). 0.9: ``alpha=`` for ``scale=``."""
    fpetsc.apply_lifting(b, forms, bcs=bcs, x0=x0, scale=scale)


def create_rectangle(comm, corners, divisions):
    """A quadrilateral rectangle mesh. Collective."""
    return dmesh.create_rectangle(comm, [np.asarray(corners[0], float), np.asarray(corners[1], float)],
                                  list(divisions), cell_type=dmesh.CellType.quadrilateral)


def fix_coordinate_element(msh) -> None:
    """Give the mesh an ``equispaced`` coordinate element (FFCx 0.5 JIT-cache fix, notes §7).

    FFCx 0.5 swaps the coordinate element for an equispaced copy in place on the first real
    compile, which changes every later form signature and causes cache misses on every run.
    Doing the swap up front makes the signatures stable. Not needed in 0.9.
    """
    dom = msh.ufl_domain()
    el = dom.ufl_coordinate_element()
    if el.sub_elements()[0].variant() is None:
        dom._ufl_coordinate_element = ufl.VectorElement(ufl.FiniteElement(
            el.family(), el.cell(), el.degree(), el.quadrature_scheme(), variant="equispaced"))


class _DropRootInfo(logging.Filter):
    """Drop sub-WARNING records of the root logger (setuptools' ``running build_ext`` lines)."""

    def filter(self, record):
        return record.name != "root" or record.levelno >= logging.WARNING


def quiet_jit_logging() -> None:
    """Silence the ``INFO:root:running build_ext`` noise of each JIT compile (notes §7).

    FFCx calls ``logging.basicConfig()`` and setuptools logs through the root logger; this adds
    a filter to every root handler that drops the root logger's own sub-WARNING records.
    """
    for h in logging.getLogger().handlers:
        if not any(isinstance(f, _DropRootInfo) for f in h.filters):
            h.addFilter(_DropRootInfo())


def read_gmsh(path: str, comm, rank: int = 0, gdim: int = 2):
    """Read a gmsh ``.msh`` (or mesh a ``.geo``) on ``rank`` and distribute it. Collective.

    Debian's ``gmshio.read_from_msh`` is broken (notes §6), so this merges the file into a gmsh
    model and calls ``model_to_mesh``. A ``.geo`` file is meshed in 2-D first.

    Returns:
        (mesh, cell_tags, facet_tags, names) where ``names`` maps physical-group names to
        ``(dim, tag)`` (identical on all ranks).
    """
    import gmsh
    from dolfinx.io import gmshio          # explicit import needed in 0.5.2

    gmsh.initialize()      # gmsh 4.8 has no isInitialized(); finalize() below pairs with it
    gmsh.option.setNumber("General.Terminal", 0)
    names = {}
    try:
        if comm.rank == rank:
            gmsh.model.add("fe2_mesh")
            if str(path).endswith(".geo"):
                gmsh.open(str(path))
                gmsh.model.mesh.generate(2)
            else:
                gmsh.merge(str(path))
            for dim, tag in gmsh.model.getPhysicalGroups():
                nm = gmsh.model.getPhysicalName(dim, tag)
                if nm:
                    names[nm] = (int(dim), int(tag))
        names = comm.bcast(names, root=rank)
        msh, ct, ft = gmshio.model_to_mesh(gmsh.model, comm, rank, gdim=gdim)
    finally:
        gmsh.finalize()
    return msh, ct, ft, names
