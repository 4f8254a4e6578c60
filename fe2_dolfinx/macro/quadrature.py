"""The one owner of the macro quadrature rule: measure, quadrature spaces, owned-point indexing.

Gauss points are numbered locally as ``p = cell * nq + k`` over the **owned** cells
(``cell < n_own``), ``k`` the point within the cell in the rule's order. The quadrature spaces
store ``x.array = [cell][point][component]`` with owned cells first (notes §2-3), so the owned
entries of a field of value size ``bs`` are ``x.array[: n_own * nq * bs]``.
"""
from __future__ import annotations

import logging

import numpy as np
import ufl
from dolfinx import fem

from . import _compat

log = logging.getLogger(__name__)

__all__ = ["QuadratureRule", "FIELD_SIZES"]

#: value sizes of the quadrature fields: P, dP/dF, Q, dQ/dF, dP/dH, dQ/dH
FIELD_SIZES = {"P": 4, "dPdF": 16, "Q": 2, "dQdF": 8, "dPdH": 32, "dQdH": 16}


class QuadratureRule:
    """Quadrature rule of degree ``degree`` on a quadrilateral mesh (2 -> 2x2 Gauss).

    Args:
        msh: the dolfinx mesh.
        degree: quadrature degree (2: 2x2 Gauss points, 4: 3x3).

    Collective: construction and :meth:`space` (JIT); everything else is local.
    """

    def __init__(self, msh, degree: int = 2):
        if degree < 1:
            raise ValueError(f"QuadratureRule: expected degree >= 1, got {degree}")
        self.msh = msh
        self.degree = int(degree)
        self.points, self.weights = _compat.make_quadrature(msh, self.degree)
        self.nq = self.points.shape[0]
        imap = msh.topology.index_map(msh.topology.dim)
        self.n_own_cells = imap.size_local
        self.n_ghost_cells = imap.num_ghosts
        self.n_own = self.n_own_cells * self.nq
        self.owned_cells = np.arange(self.n_own_cells, dtype=np.int32)
        self.dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": self.degree,
                                                          "quadrature_scheme": "default"})
        self._spaces: dict[int, fem.FunctionSpace] = {}
        self._areas = None
        self._coords = None
        self._gbound = None

    # ------------------------------------------------------------------ spaces and fields
    def space(self, dim: int):
        """The quadrature space of value size ``dim`` (cached). Collective on first call."""
        if dim not in self._spaces:
            V = _compat.quadrature_space(self.msh, self.degree, dim)
            dofs = _compat.cell_dofs(V)
            n = (self.n_own_cells + self.n_ghost_cells) * self.nq
            if dofs.size != n or not np.array_equal(dofs, np.arange(n, dtype=dofs.dtype)):
                raise RuntimeError("QuadratureRule: quadrature dofmap is not the identity "
                                   "(cell-major point order assumed by the coupler)")
            self._spaces[dim] = V
        return self._spaces[dim]

    def function(self, dim: int, name: str | None = None):
        """A new zero quadrature Function of value size ``dim``. Collective."""
        f = fem.Function(self.space(dim), name=name)
        return f

    def set_owned(self, f, values: np.ndarray) -> None:
        """Write (n_own, ...) point values into the owned entries of ``f`` (no scatter)."""
        bs = f.function_space.dofmap.index_map_bs
        f.x.array[: self.n_own * bs] = np.reshape(values, -1)

    def get_owned(self, f) -> np.ndarray:
        """The owned point values of ``f``: (n_own, value size), a view."""
        bs = f.function_space.dofmap.index_map_bs
        return f.x.array[: self.n_own * bs].reshape(self.n_own, bs)

    # ------------------------------------------------------------------ point geometry
    def coordinates(self) -> np.ndarray:
        """(n_own, 2) reference-configuration coordinates of the owned Gauss points.

        Collective on first call (JIT of the coordinate expression).
        """
        if self._coords is None:
            e = _compat.expression(ufl.SpatialCoordinate(self.msh), self.points)
            self._coords = _compat.eval_expression(e, self.msh, self.owned_cells).reshape(-1, 2)
        return self._coords

    def areas(self) -> np.ndarray:
        """(n_own,) quadrature weight times |det J| per owned point (area unit).

        ``sum(areas)`` over all ranks is the mesh area; ``sum(areas * f)`` integrates f exactly
        as the forms do. Collective on first call (JIT).
        """
        if self._areas is None:
            e = _compat.expression(abs(ufl.JacobianDeterminant(self.msh)), self.points)
            detJ = _compat.eval_expression(e, self.msh, self.owned_cells).reshape(-1, self.nq)
            self._areas = (detJ * self.weights[None, :]).reshape(-1)
        return self._areas

    def gradient_bound(self) -> np.ndarray:
        """(n_own,) an upper bound of |∇N_a| (1/length) over the cell's Q1 shape functions at
        each owned point: √2 ‖J⁻¹‖_F, since the reference gradients of the bilinear shape
        functions on [0, 1]² have norm ≤ √2 and ‖J⁻ᵀ g‖ ≤ ‖J⁻¹‖_F ‖g‖. Collective on first call
        (JIT)."""
        if self._gbound is None:
            e = _compat.expression(ufl.JacobianInverse(self.msh), self.points)
            K = _compat.eval_expression(e, self.msh, self.owned_cells).reshape(-1, 4)
            self._gbound = np.sqrt(2.0) * np.linalg.norm(K, axis=1)
        return self._gbound

    def cell_midpoints(self) -> np.ndarray:
        """(n_own_cells, 2) mean of each owned cell's Gauss points (the centre x(1/2, 1/2) for
        bilinear quads with a symmetric rule). Collective on first call."""
        return self.coordinates().reshape(self.n_own_cells, self.nq, 2).mean(axis=1)

    def cell_average(self, values: np.ndarray) -> np.ndarray:
        """Area-weighted cell averages of point values: (n_own, ...) -> (n_own_cells, ...).

        Equal to the L2 projection onto DG0 computed with this rule. Collective on first call.
        """
        w = self.areas().reshape(self.n_own_cells, self.nq)
        v = np.asarray(values).reshape((self.n_own_cells, self.nq) + np.shape(values)[1:])
        return np.einsum("cq,cq...->c...", w, v) / w.sum(axis=1).reshape(
            (-1,) + (1,) * (v.ndim - 2))
