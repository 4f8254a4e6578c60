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
from .solver import LoadPath, MacroSolver, StallRule

log = logging.getLogger(__name__)

__all__ = ["rectangle", "bounding_box", "side_facets", "cells_in_box", "FE2Setup", "build_fe2",
           "points_of_cells", "Ensemble", "global_cell_index", "split_ensemble"]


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
class Ensemble:
    """Independent draws of one region's micromesh law (a micromesh ensemble).

    Attributes:
        models: the draws' micro models (each its own micromesh; draw 0 first).
        seed: the region's seed; the assignment of elements to draws is derived from it.
        names: the sub-region names, one per draw (the scenes use ``region#k``,
            :data:`~fe2_dolfinx.scenes.schema.ENSEMBLE_SEP`).
    """

    models: list
    seed: int
    names: list


#: relative rounding of cell midpoints before they are sorted into the global cell order (far
#: above the round-off of a midpoint, far below any two cells' distance)
MIDPOINT_ROUND = 1e-9


def global_cell_index(rule: QuadratureRule, comm) -> np.ndarray:
    """(n_own_cells,) index of each owned cell in the global order of reference midpoints
    (by y, then x), the same on any number of ranks (dolfinx's own global cell numbers follow
    the partition). For a rectangle of nx × ny quads it is ``j nx + i``. Collective
    (allgather of the midpoints)."""
    mids = rule.cell_midpoints()
    parts = comm.allgather(np.ascontiguousarray(mids))
    M = np.concatenate(parts)
    if len(M) == 0:
        return np.zeros(0, np.int64)
    scale = max(float(np.max(np.ptp(M, axis=0))), 1e-300)
    key = np.round((M - M.min(axis=0)) / (MIDPOINT_ROUND * scale))
    order = np.lexsort((key[:, 0], key[:, 1]))
    gidx = np.empty(len(M), np.int64)
    gidx[order] = np.arange(len(M))
    start = sum(len(p) for p in parts[:comm.rank])
    return gidx[start:start + len(mids)]


def split_ensemble(rule: QuadratureRule, comm, name: str, ens: Ensemble, cells: np.ndarray,
                   gidx: np.ndarray | None = None) -> list[tuple]:
    """Spread a region's cells over its ensemble's draws: ``(names[k], models[k], cells_k)``.

    Each cell of the region gets the key ``derived_seed(seed, "assign", g)`` of its global
    index g (:func:`global_cell_index`); the region's cells sorted by key are dealt to the
    draws in turn (position p → draw p mod N). So every draw gets ⌊n/N⌋ or ⌈n/N⌉ of the
    region's n cells, all Gauss points of a cell share one draw, and the assignment depends on
    the mesh and the seed only, not on the rank count. Collective (allgather).

    Raises:
        InputError: more draws than the region has cells (every rank raises).
    """
    from ..errors import InputError
    from ..micro.generate import derived_seed
    n_draws = len(ens.models)
    cells = np.asarray(cells, dtype=np.int64)
    if gidx is None:
        gidx = global_cell_index(rule, comm)
    g = gidx[cells]
    allg = np.sort(np.concatenate(comm.allgather(g)))
    if n_draws > len(allg):
        raise InputError(f"region {name!r}: ensemble of {n_draws} micromeshes on "
                         f"{len(allg)} cells; expected at most one draw per cell")
    keys = np.array([derived_seed(ens.seed, "assign", int(c)) for c in allg], dtype=np.int64)
    rank = np.empty(len(allg), np.int64)
    rank[np.lexsort((allg, keys))] = np.arange(len(allg))     # ties (p ~ 2^-31) by index
    draw = rank[np.searchsorted(allg, g)] % n_draws
    return [(ens.names[k], ens.models[k], cells[draw == k]) for k in range(n_draws)]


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
              warm_start: str = "latest",
              q_tangent: bool = True, work: WorkOptions | None = None,
              stall: StallRule = StallRule()) -> FE2Setup:
    """Wire an FE² run. Collective (every rank calls it with the same arguments apart from
    rank-local cell lists).

    Args:
        msh: quadrilateral mesh.
        regions: ``(name, model, cells)`` triples; ``cells`` are owned local cell indices or
            ``None`` for every owned cell not claimed by an earlier region. ``model`` may be
            an :class:`Ensemble`: the region is then split into one sub-region per draw
            (:func:`split_ensemble`), each with its own model, so points sharing a micromesh
            are evaluated (and batched) together.
        grips: displacement-controlled boundary parts.
        use_Q, use_H: include Q / the higher-order mode H.
        quadrature_degree: 2 -> 2x2 Gauss.
        snes_options: PETSc options (without prefix) merged over the defaults.
        stall: the convergence test's stall rule.
        load_path: load stepping parameters.
        prefix: PETSc options prefix.
        warm_start: micro warm start policy (see :mod:`~fe2_dolfinx.macro.coupling`).
        q_tangent: include Q's tangent in the Jacobian. False is an experimental switch for
            the convergence comparison of ``tests/macro/test_network_fe2.py`` only.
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
    gidx = None
    for name, model, cells in regions:
        if cells is None:
            cells = np.flatnonzero(~claimed)
        cells = np.asarray(cells, dtype=np.int64)
        cells = cells[cells < rule.n_own_cells]
        claimed[cells] = True
        if isinstance(model, Ensemble):
            if gidx is None:
                gidx = global_cell_index(rule, msh.comm)
            for sub, m, c in split_ensemble(rule, msh.comm, name, model, cells, gidx):
                regs.append(Region(sub, m, points_of_cells(rule, c)))
            log.info("region %s: %d micromeshes (ensemble), %s cells each", name,
                     len(model.models), sorted({int(msh.comm.allreduce(len(r.points)))
                                                // rule.nq for r in regs[-len(model.models):]}))
        else:
            regs.append(Region(name, model, points_of_cells(rule, cells)))
    coupler = Coupler(u, rule, regs, msh.comm, use_Q=use_Q, use_H=use_H,
                      warm_start=warm_start, timings=timings, work=work)
    problem = MacroProblem(V, u, coupler, grips, q_tangent)
    solver = MacroSolver(problem, load_path, snes_options, prefix, stall)
    return FE2Setup(msh, V, u, rule, coupler, problem, solver)
