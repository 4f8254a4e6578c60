"""The whole-network reference: one fibril network filling a whole sample, gripped and solved.

FE² replaces the material of a sample by averaging areas of side ``l`` (the averaging length),
each represented by one micromesh. The reference it can be checked against is the material
itself: one network that fills the sample at the micromeshes' fibril density, grown by the same
fibrillogenesis law (:func:`~.generate.generate_sample`), held by the sample's grips (clamped
or displaced edges; the other edges free) and solved by the same engine (the network laws,
:class:`~.equilibrium.NetworkMechanics`, :func:`~.equilibrium.minimize_energy` /
:func:`~.equilibrium.solve_equilibrium`), with the gripped nodes as the prescribed "boundary"
nodes. Lengths are in averaging lengths (the RVE unit), so every law parameter (α, β, K, the
crossing barrier, the Newton step limits) means what it means in an RVE; forces are in the
fibril-law unit, the unit of FE²'s grip reactions (``docs/theory.md`` §10).

The load path: the grip displacements are scaled by a load factor λ from 0 to the target in
adaptive steps (landing on given stops), each step solved from the previous equilibrium moved
by the first-order predictor ``dx_free/dλ = −K_ii⁻¹ K_ib dx_grip/dλ`` (falling back to the
sample's homogeneous deformation), with cut-back on failure.

Pure numpy/scipy (and the engine's numba kernels); never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .clean import clean_network
from .equilibrium import NetworkMechanics, NetworkTopology, NewtonOptions, minimize_energy, \
    solve_equilibrium, solve_stabilized
from .generate import generate_sample
from .laws import AngularSpring, ExponentialLaw
from .network import SampleNetwork
from .rve import macro_stretch
from .stats import birefringence, orientation_tensor

log = logging.getLogger(__name__)

__all__ = ["SampleGrip", "DNSLoadPath", "DNSStep", "WholeNetwork", "build_sample",
           "solve_load_path", "probe_box", "SIDES", "DNS_NEWTON"]

SIDES = ("left", "right", "bottom", "top")
#: Newton options of the whole network that differ from the RVE's: no per-step limit on a
#: segment's stretch change or rotation. The limits are per point (the whole step is scaled
#: down); in a whole network some short segment somewhere always binds them, and every node's
#: step shrinks with it: on a 2 x 2 sample of 500 fibrils per area, to 10 % in 4 steps, 257
#: Newton iterations (the stretch limit binding in 203, step factors ~0.03) against 77 without
#: both limits, at the same equilibria (grip forces equal to 1e-4 of the force). The crossing
#: check, the angular-gap limit and the line search stay. The kink's active set
#: (``kink_active``) is not on by default: it saves iterations on every sample measured but
#: costs 1.37 x the CPU on 2 x 2, the same on 2 x 3 and saves 1.14 x on a 4 x 6 step
#: (``docs/performance.md``); a scene asks for it with ``params.newton = {kink_active = 5}``.
DNS_NEWTON = {"max_dstretch": math.inf, "max_rotation": math.inf}
#: a step that would leave less than this fraction of itself before a stop goes to the stop
SLIVER = 0.3
#: the tangent predictor's largest free-node move, in multiples of the step's largest grip move
#: (as the RVE's: a floppy part's sensitivities can be huge)
PREDICTOR_LIMIT = 2.0
#: distance (RVE units) within which a node lies on a sample edge (the generator puts edge tips
#: exactly on it)
EDGE_TOL = 1e-9


@dataclass(frozen=True)
class SampleGrip:
    """A gripped edge of the sample.

    Attributes:
        name: grip name (outputs: ``<name>_Rx`` ...).
        side: "left" (x = 0), "right" (x = a), "bottom" (y = 0) or "top" (y = b).
        displacement: (ux, uy) of the edge at full load, in RVE lengths (averaging lengths);
            (0, 0) is a clamp. Both components are prescribed.
    """

    name: str
    side: str
    displacement: tuple

    def __post_init__(self):
        if self.side not in SIDES:
            raise InputError(f"grip {self.name!r}: side {self.side!r} unknown; expected one of "
                             f"{list(SIDES)}")
        d = tuple(self.displacement)
        if len(d) != 2 or any(v is None or not math.isfinite(float(v)) for v in d):
            raise InputError(f"grip {self.name!r}: displacement expected two numbers (a free "
                             f"component is not supported by the whole network), got "
                             f"{self.displacement!r}")
        object.__setattr__(self, "displacement", (float(d[0]), float(d[1])))


def _on_side(X: np.ndarray, side: str, size) -> np.ndarray:
    a, b = size
    axis, val = {"left": (0, 0.0), "right": (0, a), "bottom": (1, 0.0), "top": (1, b)}[side]
    return np.abs(X[:, axis] - val) <= EDGE_TOL * max(a, b, 1.0)


def build_sample(size, density: float, kappa: float, mean_angle_deg: float, seed: int,
                 grips, *, clean: bool = True):
    """The sample's network: grown in ``[0, a] × [0, b]``, the tips on gripped edges prescribed,
    those on free edges free, then cleaned (dangling ends, among them every fibril end on a
    free edge, and parts not held by a grip are removed: they carry no load).

    Returns:
        (SampleNetwork, grip index per boundary node (k,), clean report or None). A tip on two
        gripped edges (a corner; probability zero) belongs to the first grip listed.

    Raises:
        InputError: bad parameters, or no fibril reaches a grip.
    """
    net = generate_sample(size, density, kappa, mean_angle_deg, seed)
    edge = net.boundary
    X = net.nodes[edge]
    held = np.zeros(len(edge), bool)
    for g in grips:
        held |= _on_side(X, g.side, net.size)
    net = SampleNetwork(net.nodes, net.segments, edge[held], net.fibril, net.meta, net.size) \
        if np.any(held) else None
    if net is None:
        raise InputError("whole network: no fibril reaches a gripped edge")
    report = None
    if clean:
        net, report = clean_network(net)
    Xb = net.nodes[net.boundary]
    which = np.full(len(Xb), -1)
    for k, g in enumerate(grips):
        which[(which < 0) & _on_side(Xb, g.side, net.size)] = k
    return net, which, report


@dataclass(frozen=True)
class DNSLoadPath:
    """Load stepping of the whole network (fractions of the full grip displacement).

    Attributes mirror the scene's ``[load]`` table: ``target``, ``initial_step``, ``min_step``,
    ``max_step``, ``growth`` (after a step whose solve took at most ``grow_below`` Newton
    iterations), ``cutback``, ``stops`` (loads landed on exactly). ``max_iter``: Newton
    iterations per step (a large network needs more than an RVE: its step limits cap every
    node's move per iteration).
    """

    target: float = 1.0
    initial_step: float = 0.1
    min_step: float = 1e-4
    max_step: float = 1.0
    growth: float = 1.5
    grow_below: int = 30
    cutback: float = 0.5
    stops: tuple = ()
    max_iter: int = 500


@dataclass
class DNSStep:
    """One accepted load step."""

    step: int
    load: float
    dlam: float
    reactions: dict              # grip name -> (Rx, Ry), force the grip exerts on the network
    displacement: dict           # grip name -> (ux, uy) at this load (RVE lengths)
    iterations: int
    residual: float
    cutbacks: int
    wall: float
    cpu: float
    stable: bool | None
    predictor: str
    next_dlam: float | None = None   # the increment the path tries next (a resumed path's)

    def to_dict(self) -> dict:
        return {"step": self.step, "load": self.load, "dlam": self.dlam,
                "reactions": {k: list(v) for k, v in self.reactions.items()},
                "grip_displacement": {k: list(v) for k, v in self.displacement.items()},
                "iterations": self.iterations, "residual": self.residual,
                "cutbacks": self.cutbacks, "wall": self.wall, "cpu": self.cpu,
                "stable": self.stable, "predictor": self.predictor, "next_dlam": self.next_dlam}


@dataclass(eq=False)
class WholeNetwork:
    """A gripped sample network with its laws (the whole-network model).

    Args:
        network: the cleaned :class:`~.network.SampleNetwork` (boundary = gripped nodes).
        grip_of: (k,) grip index of each boundary node (:func:`build_sample`).
        grips: the :class:`SampleGrip` list.
        law, angular, rotation: as :class:`~.rve.NetworkRVE`.
        cap: "macro" (the grips' nominal homogeneous stretch + ``cap_offset``, the RVE's rule
            applied to the sample as a whole), a number (a fixed cap) or None.
        newton: Newton options (default: the RVE's with :data:`DNS_NEWTON`).
        solver: "auto" (as the RVE: the energy descent for energy-based rotations, the
            stabilised Newton for the chord model), "minimize", "stabilized" or "newton"
            (damped residual Newton).
        backend: the engine backend ("auto", "numba", "numpy").
    """

    network: SampleNetwork
    grip_of: np.ndarray
    grips: list
    law: object = field(default_factory=ExponentialLaw)
    angular: object = field(default_factory=AngularSpring)
    rotation: str = "energy"
    cap: object = "macro"
    cap_offset: float = 0.05
    newton: NewtonOptions = field(default_factory=lambda: NewtonOptions(**DNS_NEWTON))
    solver: str = "auto"
    backend: str = "auto"

    def __post_init__(self):
        if self.solver == "auto":
            self.solver = "stabilized" if self.rotation == "chord" else "minimize"
        if self.solver not in ("newton", "minimize", "stabilized"):
            raise InputError(f"solver: expected 'auto', 'newton', 'minimize' or 'stabilized', "
                             f"got {self.solver!r}")
        if self.solver == "minimize" and self.rotation == "chord":
            raise InputError("solver = 'minimize' needs an energy: the chord model has none")
        self.topo = NetworkTopology(self.network, self.rotation)
        self.mech = NetworkMechanics(self.topo, self.law,
                                     None if self.rotation == "none" else self.angular,
                                     backend=self.backend)
        self.backend = self.mech.backend
        net = self.network
        self.X = net.nodes.copy()
        bnodes = self.topo.bnodes
        self.grip_of = np.asarray(self.grip_of, dtype=np.int64)
        if len(self.grip_of) != len(bnodes) or np.any(self.grip_of < 0):
            raise InputError("whole network: every boundary node needs its grip")
        U = np.array([g.displacement for g in self.grips], dtype=float)
        self.U_b = U[self.grip_of]                        # (k, 2) full-load displacement
        self.F_nominal_rate = self._nominal_rate()

    # ------------------------------------------------------------------ drive
    def _nominal_rate(self) -> np.ndarray:
        """d F_nominal / dλ (2, 2): the homogeneous deformation the grips impose on the sample
        as a whole (for the cap and the affine guess): from a left/right pair the x column,
        from a bottom/top pair the y column; zero where no pair is gripped."""
        a, b = self.network.size
        by = {g.side: np.asarray(g.displacement) for g in self.grips}
        G = np.zeros((2, 2))
        if "left" in by and "right" in by:
            G[:, 0] = (by["right"] - by["left"]) / a
        if "bottom" in by and "top" in by:
            G[:, 1] = (by["top"] - by["bottom"]) / b
        return G

    def nominal_F(self, lam: float) -> np.ndarray:
        return np.eye(2) + lam * self.F_nominal_rate

    def caps(self, lam: float):
        """(1,) stretch cap at load ``lam`` (None without a cap)."""
        if self.cap is None:
            return None
        if self.cap == "macro":
            lam_m, _ = macro_stretch(self.nominal_F(lam)[None])
            return lam_m + self.cap_offset
        return np.array([float(self.cap)])

    def boundary_positions(self, lam: float) -> np.ndarray:
        return self.X[self.topo.bnodes] + lam * self.U_b

    def affine_move(self, dlam: float) -> np.ndarray:
        """(nf_nodes, 2) free-node move of the sample's homogeneous deformation over ``dlam``,
        plus the mean grip translation (a clamp at x = 0 keeps the left edge in place)."""
        Xf = self.X[self.topo.fnodes]
        lo = np.zeros(2)
        by = {g.side: np.asarray(g.displacement) for g in self.grips}
        if "left" in by:
            lo = by["left"]
        elif "bottom" in by:
            lo = by["bottom"]
        return dlam * (lo[None, :] + Xf @ self.F_nominal_rate.T)

    # ------------------------------------------------------------------ output
    def reactions(self, g: np.ndarray) -> dict:
        """grip name -> (Rx, Ry): the force each grip exerts on the network (Σ of its nodes'
        ``g_b``, the force holding them)."""
        topo = self.topo
        fb = g.reshape(-1)[topo.bdofs].reshape(-1, 2)
        out = {}
        for k, gr in enumerate(self.grips):
            s = fb[self.grip_of == k].sum(axis=0)
            out[gr.name] = (float(s[0]), float(s[1]))
        return out

    def grip_displacements(self, lam: float) -> dict:
        return {g.name: (lam * g.displacement[0], lam * g.displacement[1]) for g in self.grips}

    # ------------------------------------------------------------------ solves
    def solve(self, x_init: np.ndarray, lam: float, theta_ref, max_iter: int):
        """Equilibrium at load ``lam`` from positions ``x_init`` (N, 2) (grip nodes already
        placed). Returns the :class:`~.equilibrium.EquilibriumResult` of one point."""
        cap = self.caps(lam)
        x0 = x_init[None]
        th = None if theta_ref is None else np.asarray(theta_ref)[None]
        if self.solver == "minimize":
            return minimize_energy(self.mech, x0, cap, self.newton, theta_ref=th,
                                   max_iter=max_iter)
        if self.solver == "stabilized":
            return solve_stabilized(self.mech, x0, cap, self.newton, theta_ref=th,
                                    max_iter=max_iter)
        opts = NewtonOptions(**{**self.newton.__dict__, "max_iter": max_iter})
        return solve_equilibrium(self.mech, x0, cap, opts, theta_ref=th)

    def valid(self, x: np.ndarray, lam: float, theta_ref) -> bool:
        ev = self.mech.evaluate(x[None], self.caps(lam), need_K=False,
                                theta_ref=None if theta_ref is None else theta_ref[None])
        return bool(np.all(np.isfinite(ev["g"])))

    def tangent_rate(self, x: np.ndarray, lam: float, theta_ref, K=None):
        """dx_free/dλ (nf,) at an equilibrium: ``−K_ii⁻¹ K_ib dx_b/dλ`` (the cap's dependence
        on λ left out: it only seeds the next solve). None where K_ii is singular."""
        topo = self.topo
        if topo.nf == 0:
            return np.zeros(0)
        if K is None:
            K = self.mech.evaluate(x[None], self.caps(lam), need_K=True,
                                   theta_ref=None if theta_ref is None else theta_ref[None])["K"]
        K = np.asarray(K).reshape(1, -1)
        Kib = topo.block_matrix("ib", K[0, topo.kslice("ib")])
        rhs = -(Kib @ self.U_b.reshape(-1))
        lu = self.mech.factorize(np.ascontiguousarray(K[:, topo.kslice("ii")]))
        if np.any(lu.singular):
            return None
        dx = lu.solve(rhs[None])[0]
        return dx if np.all(np.isfinite(dx)) else None


def _stop_list(path: DNSLoadPath) -> list:
    return sorted({float(s) for s in path.stops if 0.0 < s < path.target} | {path.target})


def solve_load_path(model: WholeNetwork, path: DNSLoadPath = DNSLoadPath(), on_step=(),
                    x_start=None, lam_start: float = 0.0, theta_start=None,
                    dlam_start: float | None = None, step_start: int = 0):
    """March the grips from ``lam_start`` to ``path.target``; returns the accepted steps.

    ``on_step``: callables ``f(model, step, x, result)`` after each accepted step (``x`` the
    equilibrium positions (N, 2), ``result`` the equilibrium record). A failed step is cut back
    by ``path.cutback``; below ``path.min_step`` the path stops and the steps so far are
    returned with ``model.failed`` set to the message (nothing raised: the outputs so far
    stand).

    A path resumed from a saved equilibrium: ``x_start`` (N, 2) at ``lam_start``, its angles
    ``theta_start`` (n_triples,) (default: measured from ``x_start``, the branch nearest the
    reference angles), the next increment ``dlam_start`` (default ``path.initial_step``) and
    the number of steps already taken ``step_start``; the tangent predictor is rebuilt at
    ``x_start``.
    """
    topo = model.topo
    fn = topo.fnodes
    x = model.X.copy() if x_start is None else np.array(x_start, float)
    lam = float(lam_start)
    theta = None if theta_start is None else np.array(theta_start, float)
    rate = None
    if x_start is not None:
        if theta is None and len(topo.triples):
            theta = model.mech.evaluate(x[None], model.caps(lam), need_K=False)["theta"][0]
        rate = model.tangent_rate(x, lam, theta) if lam > 0 else None
    dlam = float(path.initial_step if dlam_start is None else dlam_start)
    steps, k, cut = [], int(step_start), 0
    model.failed = None
    stops = _stop_list(path)
    while lam < path.target - 1e-12:
        nxt = next(s for s in stops if s > lam + 1e-12)
        trial = min(lam + dlam, nxt)
        if nxt - trial < SLIVER * dlam:               # no sliver step before a stop
            trial = nxt
        d = trial - lam
        t0, c0 = time.perf_counter(), time.process_time()
        tried = []
        eq = None
        grip_move = d * float(np.max(np.abs(model.U_b), initial=0.0))
        for how in ("tangent", "affine", "none"):
            if how == "tangent" and rate is None:
                continue
            if how == "tangent":
                dx = d * rate.reshape(-1, 2)
                big = float(np.max(np.abs(dx), initial=0.0))
                if big > PREDICTOR_LIMIT * grip_move:      # a floppy part's huge sensitivity
                    dx *= PREDICTOR_LIMIT * grip_move / big
            elif how == "affine":
                dx = model.affine_move(d)
            else:
                dx = np.zeros((len(fn), 2))
            # the largest fraction of the move (1, 1/2, 1/4, 1/8) that is a valid start (no
            # segment moved past its angular neighbour: the solvers cannot repair that)
            xi = None
            for frac in (1.0, 0.5, 0.25, 0.125):
                xt = x.copy()
                xt[topo.bnodes] = model.boundary_positions(trial)
                xt[fn] += frac * dx
                if model.valid(xt, trial, theta):
                    xi = xt
                    break
            if xi is None:
                tried.append(f"{how}: invalid start")
                continue
            if frac < 1.0:
                how = f"{how}x{frac:g}"
            eq = model.solve(xi, trial, theta, path.max_iter)
            if bool(eq.converged[0]):
                break
            tried.append(f"{how}: not converged in {int(eq.iterations[0])} its "
                         f"(residual {float(eq.residual[0]):.2e})")
            eq = None
        if eq is None:
            cut += 1
            log.info("whole network: step to load %.5g failed (%s); cutting back", trial,
                     "; ".join(tried))
            dlam *= path.cutback
            if dlam < path.min_step:
                model.failed = (f"load step from lam={lam:.6g} failed after {cut} cut-backs "
                                f"(step below min_step {path.min_step})")
                log.warning("whole network: %s", model.failed)
                break
            continue
        if tried:
            log.debug("whole network: load %.5g: %s before the %s start", trial,
                      "; ".join(tried), how)
        x = eq.x[0].copy()
        theta = eq.theta[0].copy()
        lam = trial
        k += 1
        its = int(eq.iterations[0])
        K = eq.K
        rate = model.tangent_rate(x, lam, theta, K)
        stable = None
        if topo.nf:        # all pivots positive (chord model: of its LDU, as the RVE's verdict)
            lu = model.mech.factorize(np.ascontiguousarray(K[:, topo.kslice("ii")]))
            neg = int(lu.negative_pivots()[0])
            stable = None if neg < 0 else neg == 0
        rec = DNSStep(step=k, load=lam, dlam=d, reactions=model.reactions(eq.g[0]),
                      displacement=model.grip_displacements(lam), iterations=its,
                      residual=float(eq.residual[0]), cutbacks=cut,
                      wall=time.perf_counter() - t0, cpu=time.process_time() - c0,
                      stable=stable, predictor=how)
        cut = 0
        if its <= path.grow_below:
            dlam = min(dlam * path.growth, path.max_step)
        rec.next_dlam = dlam
        steps.append(rec)
        log.info("whole network: step %d load %.5g (+%.3g): %d its, %s predictor, grip "
                 "forces %s, %.1f s", k, lam, d, its, how,
                 {n: round(v[0], 6) for n, v in rec.reactions.items()}, rec.wall)
        for f in on_step:
            f(model, rec, x, eq)
    return steps


def probe_box(model: WholeNetwork, x: np.ndarray, lo, hi) -> dict:
    """Orientation and birefringence proxies of the segments whose reference midpoints lie in
    the box ``[lo, hi]`` (RVE lengths), as the RVE's extras (``docs/theory.md`` §8): Ω over
    those segments (current lengths), ``γ = (Ω₁ − Ω₂) Σℓ / a`` with ``a`` the box's current
    area (reference area × det of the least-squares affine map of the box's nodes), φ.

    Returns:
        dict of floats: ``gamma``, ``gamma_xx``, ``gamma_yy``, ``phi`` (rad), ``phi_deg``,
        ``cos_phi``, ``sin_phi``, ``Omega_xx``, ``Omega_xy``, ``Omega_yy``, ``segments``,
        ``area`` (all NaN without a segment in the box).
    """
    seg = model.network.segments
    X = model.X
    mid = 0.5 * (X[seg[:, 0]] + X[seg[:, 1]])
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    inside = np.all((mid >= lo) & (mid <= hi), axis=1)
    keys = ("gamma", "gamma_xx", "gamma_yy", "phi", "phi_deg", "cos_phi", "sin_phi",
            "Omega_xx", "Omega_xy", "Omega_yy")
    if not np.any(inside):
        return {**{k: float("nan") for k in keys}, "segments": 0, "area": float("nan")}
    s = seg[inside]
    nodes = np.unique(s)
    A = np.column_stack([np.ones(len(nodes)), X[nodes]])
    coef, *_ = np.linalg.lstsq(A, x[nodes], rcond=None)
    F = coef[1:].T
    area = float(np.prod(hi - lo) * abs(np.linalg.det(F))) if len(nodes) >= 3 else float(np.prod(hi - lo))
    Om, tot = orientation_tensor(x, s)
    b = birefringence(Om, tot, area)
    out = {k: float(b[k]) for k in keys[:7]}
    out.update(Omega_xx=float(Om[0, 0]), Omega_xy=float(Om[0, 1]), Omega_yy=float(Om[1, 1]),
               segments=int(inside.sum()), area=area)
    return out
