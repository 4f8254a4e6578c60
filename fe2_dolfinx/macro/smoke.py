"""A small dolfinx solve with a known answer: a check of the stack (``tests/macro/test_smoke_dolfinx.py``).

A patch test for finite-strain hyperelasticity (compressible neo-Hooke, plane strain) on a
mesh of *distorted* bilinear quadrilaterals of the unit square:

* left edge ``u_x = 0``, bottom edge ``u_y = 0``, top edge ``u_y = stretch * H``, right edge
  traction free, no body force;
* the exact solution is the homogeneous uniaxial-stress deformation ``F = diag(a, b)`` with
  ``b = 1 + stretch`` and ``a`` the root of ``P_xx(a, b) = 0``; its displacement is linear in
  the physical coordinates, so Q1 elements reproduce it exactly on any mesh (the patch test);
* the printed number is the top reaction ``R_y = P_yy(a, b) * W``, computed as the action of
  the residual on the top-edge y-dofs, and compared with the closed form.

Strain energy (per reference area): ``psi = mu/2 (tr C - 2) - mu ln J + lmbda/2 (ln J)^2``, so
``P = mu (F - F^-T) + lmbda ln(J) F^-T``. Units are arbitrary but consistent (mu, lmbda in
force per length for this 2-D membrane; the reaction in force).

:func:`solve_patch_test` runs serially or under mpirun; with ``outdir`` it writes ``smoke.xdmf``
(mesh and displacement) and ``smoke.json`` (the numbers) there.
"""
from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["exact_uniaxial", "solve_patch_test", "SmokeResult"]


def exact_uniaxial(stretch: float, mu: float, lmbda: float) -> tuple[float, float, float]:
    """Closed-form uniaxial-stress state of the plane-strain neo-Hooke law.

    Returns:
        ``(a, b, P_yy)``: lateral stretch, axial stretch ``1 + stretch`` and the axial first
        Piola stress. ``a`` solves ``mu (a^2 - 1) + lmbda ln(a b) = 0`` (``a P_xx = 0``), a
        strictly increasing function of ``a > 0``, by Newton's method from ``a = 1``.
    """
    b = 1.0 + stretch
    a = 1.0
    for _ in range(100):
        f = mu * (a * a - 1.0) + lmbda * math.log(a * b)
        step = f / (2.0 * mu * a + lmbda / a)
        a -= step
        if abs(step) <= 4 * sys.float_info.epsilon * a:
            break
    J = a * b
    P_yy = mu * (b - 1.0 / b) + lmbda * math.log(J) / b
    return a, b, P_yy


@dataclass
class SmokeResult:
    """What :func:`solve_patch_test` computed (the same on every rank)."""

    n: int
    ranks: int
    stretch: float
    newton_iterations: int
    converged: bool
    reaction_y: float  # top reaction from the residual action
    reaction_y_exact: float  # P_yy(a, b) * W
    max_error_u: float  # max nodal |u - u_exact| over the mesh
    seconds: float


def solve_patch_test(comm=None, n: int = 4, stretch: float = 0.2, mu: float = 1.0,
                     lmbda: float = 2.0, outdir: str | Path | None = None) -> SmokeResult:
    """Solve the neo-Hooke patch test on an ``n x n`` distorted quad mesh. Collective.

    Args:
        comm: MPI communicator (default ``MPI.COMM_WORLD``).
        n: cells per side (>= 2 so that interior nodes exist and get distorted).
        stretch: axial engineering strain imposed at the top edge.
        mu, lmbda: Lamé parameters of the plane-strain neo-Hooke law.
        outdir: where to write ``smoke.xdmf`` and ``smoke.json`` (nothing written if None).

    The Newton linear systems are solved by MUMPS (LU); the PETSc options are removed from
    the options database after use.
    """
    import numpy as np
    import ufl
    from dolfinx import fem, mesh
    from dolfinx.fem.petsc import NonlinearProblem
    from dolfinx.nls.petsc import NewtonSolver
    from mpi4py import MPI
    from petsc4py import PETSc

    from .._logging import silence_build_chatter

    silence_build_chatter()
    comm = MPI.COMM_WORLD if comm is None else comm
    t0 = time.perf_counter()
    W = H = 1.0
    msh = mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([W, H])], [n, n],
                                cell_type=mesh.CellType.quadrilateral)
    # Distort the interior nodes (a smooth map of the position, so ghost copies agree; boundary
    # nodes stay put because the bubble vanishes there). Max shift ~0.05 < h/2 for n <= 8.
    x = msh.geometry.x
    xi, eta = x[:, 0] / W, x[:, 1] / H
    bubble = xi * (1 - xi) * eta * (1 - eta)
    x[:, 0] += 0.8 * W * bubble * (1.0 + xi - eta)
    x[:, 1] += 0.8 * H * bubble * (1.0 - xi + 2.0 * eta)

    V = fem.VectorFunctionSpace(msh, ("Lagrange", 1))
    u, v = fem.Function(V, name="u"), ufl.TestFunction(V)
    fdim = msh.topology.dim - 1
    tol = 1e-12 * max(W, H)

    def facets(marker):
        return mesh.locate_entities_boundary(msh, fdim, marker)

    left = facets(lambda p: np.isclose(p[0], 0.0, atol=tol))
    bottom = facets(lambda p: np.isclose(p[1], 0.0, atol=tol))
    top = facets(lambda p: np.isclose(p[1], H, atol=tol))
    dofs_left_x = fem.locate_dofs_topological(V.sub(0), fdim, left)
    dofs_bottom_y = fem.locate_dofs_topological(V.sub(1), fdim, bottom)
    dofs_top_y = fem.locate_dofs_topological(V.sub(1), fdim, top)
    zero = PETSc.ScalarType(0.0)
    bcs = [
        fem.dirichletbc(zero, dofs_left_x, V.sub(0)),
        fem.dirichletbc(zero, dofs_bottom_y, V.sub(1)),
        fem.dirichletbc(PETSc.ScalarType(stretch * H), dofs_top_y, V.sub(1)),
    ]

    d = len(u)
    F = ufl.variable(ufl.Identity(d) + ufl.grad(u))
    J = ufl.det(F)
    Finv_T = ufl.inv(F).T
    P = mu * (F - Finv_T) + lmbda * ufl.ln(J) * Finv_T
    R = ufl.inner(P, ufl.grad(v)) * ufl.dx

    problem = NonlinearProblem(R, u, bcs=bcs)
    newton = NewtonSolver(comm, problem)
    newton.convergence_criterion = "residual"
    newton.rtol = 1e-14
    newton.atol = 1e-12
    newton.max_it = 25
    ksp = newton.krylov_solver
    opts = PETSc.Options()
    prefix = ksp.getOptionsPrefix()
    if not prefix:               # never into PETSc's global options (every solver object)
        prefix = "smoke_"
        ksp.setOptionsPrefix(prefix)
    ksp_opts = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
    for key, value in ksp_opts.items():
        opts[prefix + key] = value
    ksp.setFromOptions()
    try:
        iterations, converged = newton.solve(u)     # the factorisation reads them here
    finally:
        for key in ksp_opts:
            opts.delValue(prefix + key)
    u.x.scatter_forward()

    # Reaction: the residual acting on w = 1 at the top y-dofs (exact and consistent).
    w = fem.Function(V)
    w.x.array[dofs_top_y] = 1.0
    reaction = comm.allreduce(fem.assemble_scalar(fem.form(ufl.replace(R, {v: w}))), op=MPI.SUM)

    a, b, P_yy = exact_uniaxial(stretch, mu, lmbda)
    u_exact = fem.Function(V)
    u_exact.interpolate(lambda p: np.vstack([(a - 1.0) * p[0], (b - 1.0) * p[1]]))
    n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
    err_local = float(np.max(np.abs(u.x.array[:n_owned] - u_exact.x.array[:n_owned]), initial=0.0))
    max_error = comm.allreduce(err_local, op=MPI.MAX)

    result = SmokeResult(
        n=n, ranks=comm.size, stretch=stretch, newton_iterations=int(iterations),
        converged=bool(converged), reaction_y=float(reaction), reaction_y_exact=P_yy * W,
        max_error_u=float(max_error), seconds=time.perf_counter() - t0,
    )
    if outdir is not None:
        from dolfinx.io import XDMFFile

        out = Path(outdir)
        if comm.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
        comm.barrier()
        with XDMFFile(comm, str(out / "smoke.xdmf"), "w") as xf:
            xf.write_mesh(msh)
            xf.write_function(u)
        if comm.rank == 0:
            (out / "smoke.json").write_text(json.dumps(asdict(result), indent=2) + "\n")
    return result
