"""Assembling an FE² run from its parts: mesh helpers and :func:`build_fe2`.

The scene loader (:mod:`fe2_dolfinx.scenes`) and the tests use this; it wires the quadrature
rule, the coupler, the problem and the solver in the one collective order every rank follows.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from dolfinx import fem, mesh as dmesh

from . import _compat
from .coupling import Coupler, Region, Timings, WorkOptions
from .problem import Grip, MacroProblem
from .quadrature import QuadratureRule
from .solver import LoadPath, MacroSolver

log = logging.getLogger(__name__)

__all__ = ["rectangle", "bounding_box", "side_facets", "cells_in_box", "FE2Setup", "build_fe2",
           "points_of_cells"]


def rectangle(comm, size, divisions, origin=(0.0, 0.0)):
    """A quadrilateral mesh of the rectangle [x0, x0+Lx] x [y0, y0+Ly]. Collective.

    Args:
        size: (Lx, Ly) in the length unit.
        divisions: (nx, ny) number of quads.
    """
    o = np.asarray(origin, dtype=float)
    msh = _compat.create_rectangle(comm, [o, o + np.asarray(size, dtype=float)], divisions)
    _compat.fix_coordinate_element(msh)
    return msh


def bounding_box(msh) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners (2,) of the mesh's bounding box over all ranks. Collective."""
    from mpi4py import MPI
    x = msh.geometry.x[:, :2]
    lo = x.min(axis=0) if len(x) else np.full(2, np.inf)
    hi = x.max(axis=0) if len(x) else np.full(2, -np.inf)
    glo, ghi = np.empty(2), np.empty(2)
    msh.comm.Allreduce(np.ascontiguousarray(lo), glo, op=MPI.MIN)
    msh.comm.Allreduce(np.ascontiguousarray(hi), ghi, op=MPI.MAX)
    return glo, ghi


def side_facets(msh, side: str) -> np.ndarray:
    """Local facets on a side of the mesh's bounding box: left, right, bottom, top. Collective
    (bounding box allreduce)."""
    lo, hi = bounding_box(msh)
    # geometric tolerance: 1e-8 of the domain size, far above round-off of the node coordinates
    tol = 1e-8 * float(np.max(hi - lo))
    axis, val = {"left": (0, lo[0]), "right": (0, hi[0]), "bottom": (1, lo[1]),
                 "top": (1, hi[1])}[side]
    return dmesh.locate_entities_boundary(msh, msh.topology.dim - 1,
                                          lambda X: np.abs(X[axis] - val) < tol)


def points_of_cells(rule: QuadratureRule, cells: np.ndarray) -> np.ndarray:
    """Owned Gauss point indices of the given owned local cells (sorted)."""
    cells = np.asarray(cells, dtype=np.int64)
    cells = np.sort(cells[cells < rule.n_own_cells])
    return (cells[:, None] * rule.nq + np.arange(rule.nq)[None, :]).reshape(-1)


def cells_in_box(rule: QuadratureRule, lo, hi) -> np.ndarray:
    """Owned local cells whose midpoint lies in the closed box [lo, hi] (length unit)."""
    mid = rule.cell_midpoints()
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    inside = np.all((mid >= lo) & (mid <= hi), axis=1)
    return np.flatnonzero(inside)


@dataclass
class FE2Setup:
    """Everything a run holds: mesh, spaces, fields, problem and solver."""

    msh: object
    V: object
    u: object
    rule: QuadratureRule
    coupler: Coupler
    problem: MacroProblem
    solver: MacroSolver


def build_fe2(msh, regions: list[tuple], grips: list[Grip], *, use_Q: bool = False,
              use_H: bool = False, quadrature_degree: int = 2, snes_options: dict | None = None,
              load_path: LoadPath = LoadPath(), prefix: str = "fe2_",
              warm_start: str = "latest", jit_params: dict | None = None,
              q_tangent: bool = True, work: WorkOptions | None = None) -> FE2Setup:
    """Wire an FE² run. Collective (every rank calls it with the same arguments apart from
    rank-local cell lists).

    Args:
        msh: quadrilateral mesh.
        regions: ``(name, model, cells)`` triples; ``cells`` are owned local cell indices or
            ``None`` for every owned cell not claimed by an earlier region.
        grips: displacement-controlled boundary parts.
        use_Q, use_H: include Q / the higher-order mode H.
        quadrature_degree: 2 -> 2x2 Gauss.
        snes_options: PETSc options merged over the defaults.
        load_path: load stepping parameters.
        prefix: PETSc options prefix.
        warm_start: micro warm start policy (see :mod:`~fe2_dolfinx.macro.coupling`).
        q_tangent: include Q's tangent in the Jacobian (False: convergence studies only).
        work: micro work options (reuse, sharing, balancing; :class:`~.coupling.WorkOptions`).
    """
    _compat.quiet_jit_logging()
    _compat.fix_coordinate_element(msh)
    timings = Timings()
    V = _compat.vector_space(msh, 1)
    u = fem.Function(V, name="u")
    rule = QuadratureRule(msh, quadrature_degree)
    claimed = np.zeros(rule.n_own_cells, dtype=bool)
    regs = []
    for name, model, cells in regions:
        if cells is None:
            cells = np.flatnonzero(~claimed)
        cells = np.asarray(cells, dtype=np.int64)
        cells = cells[cells < rule.n_own_cells]
        claimed[cells] = True
        regs.append(Region(name, model, points_of_cells(rule, cells)))
    coupler = Coupler(u, rule, regs, msh.comm, use_Q=use_Q, use_H=use_H,
                      warm_start=warm_start, timings=timings, work=work)
    problem = MacroProblem(V, u, coupler, grips, jit_params, q_tangent)
    solver = MacroSolver(problem, load_path, snes_options, prefix)
    return FE2Setup(msh, V, u, rule, coupler, problem, solver)
