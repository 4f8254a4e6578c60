"""Executable contract checks that every micro model's tests call.

:func:`check_micro_model` evaluates a model through :mod:`.protocol` and checks

* the state: ``initial_state`` and every response's state are :class:`~.protocol.ArrayState`
  bundles of as many points as were evaluated, with the same array names and per-point shapes
  (what checkpoints, sharing and balancing rely on), and a point's trial state does not depend
  on the other points of the batch (its names and shapes);
* shapes and finiteness of what was asked for (and ``None`` for what was not);
* purity: neither the kinematics nor the state passed in are modified;
* the extras: with ``want.extras`` exactly the declared keys (``extra_shapes``) with their
  per-point shapes;
* the geometry, where the model implements :class:`~.protocol.MicroGeometry`: node positions of
  shape (n, N, 2), finite, equal to the reference nodes at F = I from the initial state;
* consistent tangents: dP/dF, dQ/dF, dP/dH, dQ/dH against central finite differences;
* objectivity: P(RF, RH) = R P(F, H) and Q(RF, RH) = R Q(F, H) for a rotation R;
* batch = one-by-one: evaluating the points together equals evaluating them one at a time.

Tolerances. Central differences with step ``h`` have truncation error O(h^2 |P'''|) and
round-off O(eps |P|/h). For iterative models the FD quotient also carries the micro solver's
residual noise dP/h, which dominates for the H-derivatives (H moves the boundary by only about
l h/8). Measured on a 130-fibril network (Newton rtol 1e-12): h = 1e-6 gives 1.6e-5 on dP/dH
(noise), h = 1e-4 gives 2e-6 on dP/dF (truncation), h = 1e-5 gives <= 3.3e-7 on all four;
hence the defaults h = 1e-5 and rtol = 1e-5 (30 times what was seen).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from .protocol import (ArrayState, Kinematics, MicroGeometry, MicroModel, MicroResponse, Want,
                       extra_shapes)

__all__ = ["check_micro_model", "ConformanceReport", "fd_tangents", "random_rotation"]


@dataclass
class ConformanceReport:
    """Relative errors found by :func:`check_micro_model` (name -> value) and failures."""

    errors: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failures

    def __str__(self):
        lines = [f"{k}: {v:.3e}" for k, v in self.errors.items()]
        return "; ".join(lines) + ("" if self.ok else "\nFAILED: " + "; ".join(self.failures))


def random_rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _snapshot(obj):
    return copy.deepcopy(obj)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if hasattr(a, "arrays") and hasattr(b, "arrays"):
        return a.arrays.keys() == b.arrays.keys() and all(_same(a.arrays[k], b.arrays[k]) for k in a.arrays)
    if hasattr(a, "__dict__") and hasattr(b, "__dict__"):
        return all(_same(v, b.__dict__.get(k)) for k, v in a.__dict__.items())
    return a == b


def fd_tangents(model: MicroModel, kin: Kinematics, state, *, h: float = 1e-6, with_Q: bool = False):
    """Central finite differences of P (and Q) w.r.t. F and (if ``kin.H``) H.

    Returns a dict with ``dPdF`` (n,2,2,2,2), ``dQdF`` (n,2,2,2) and, where H is given,
    ``dPdH`` (n,2,2,2,2,2), ``dQdH`` (n,2,2,2,2); H perturbations are symmetric (H_kLM and H_kML
    together), matching the protocol's convention.
    """
    n = kin.n
    want = Want(tangent=False, Q=with_Q)
    out = {"dPdF": np.zeros((n, 2, 2, 2, 2))}
    if with_Q:
        out["dQdF"] = np.zeros((n, 2, 2, 2))
    for k in range(2):
        for L in range(2):
            d = np.zeros((2, 2))
            d[k, L] = h
            rp = model.evaluate(Kinematics(kin.F + d, kin.H), state, want)
            rm = model.evaluate(Kinematics(kin.F - d, kin.H), state, want)
            out["dPdF"][..., k, L] = (rp.P - rm.P) / (2 * h)
            if with_Q:
                out["dQdF"][..., k, L] = (rp.Q - rm.Q) / (2 * h)
    if kin.H is not None:
        out["dPdH"] = np.zeros((n, 2, 2, 2, 2, 2))
        if with_Q:
            out["dQdH"] = np.zeros((n, 2, 2, 2, 2))
        for k in range(2):
            for L in range(2):
                for M in range(L, 2):
                    d = np.zeros((2, 2, 2))
                    d[k, L, M] += h / 2
                    d[k, M, L] += h / 2
                    rp = model.evaluate(Kinematics(kin.F, kin.H + d), state, want)
                    rm = model.evaluate(Kinematics(kin.F, kin.H - d), state, want)
                    # d = h/2 (e_LM + e_ML): the quotient is ½(∂_LM + ∂_ML) = the symmetrised partial
                    dP = (rp.P - rm.P) / (2 * h)
                    out["dPdH"][..., k, L, M] = dP
                    out["dPdH"][..., k, M, L] = dP
                    if with_Q:
                        dQ = (rp.Q - rm.Q) / (2 * h)
                        out["dQdH"][..., k, L, M] = dQ
                        out["dQdH"][..., k, M, L] = dQ
    return out


def _rel(a, b):
    scale = max(np.max(np.abs(b)), 1e-300)
    return float(np.max(np.abs(a - b)) / scale)


def _state_failures(where: str, state, n: int, like: ArrayState | None = None) -> list:
    """What is wrong with ``state`` as the contract's state of ``n`` points ([] if nothing).
    ``like``: a state whose array names and per-point shapes it must have (trailing shapes
    may grow, never shrink: see :class:`~.protocol.ArrayState`)."""
    if not isinstance(state, ArrayState):
        return [f"{where}: expected an ArrayState (fe2_dolfinx.micro.protocol) of {n} points, "
                f"got {type(state).__name__}; the macro side checkpoints, shares and balances "
                f"states through its operations (an empty ArrayState(n, {{}}) for a model "
                f"without history)"]
    out = []
    if state.n != n:
        out.append(f"{where}: expected {n} points, got an ArrayState of {state.n}")
    if like is not None:
        if set(state.arrays) != set(like.arrays):
            out.append(f"{where}: array names {sorted(state.arrays)} differ from the initial "
                       f"state's {sorted(like.arrays)}")
        else:
            for k, a in state.arrays.items():
                b = like.arrays[k]
                if a.ndim != b.ndim or any(x < y for x, y in zip(a.shape[1:], b.shape[1:])):
                    out.append(f"{where}[{k!r}]: per-point shape {a.shape[1:]}, the initial "
                               f"state's {b.shape[1:]}")
    return out


def _extras_failures(model, kin: Kinematics, state) -> list:
    """The extras of one evaluation against the model's declaration."""
    n = kin.n
    decl = extra_shapes(model)
    r = model.evaluate(kin, state, Want(tangent=False, Q=False, extras=True))
    got = dict(r.extras or {})
    out = []
    if set(got) != set(decl):
        out.append(f"extras: returned keys {sorted(got)}, declared (extra_shapes) "
                   f"{sorted(decl)}; declare every extra with its per-point shape")
    for k in sorted(set(got) & set(decl)):
        if np.shape(got[k]) != (n,) + decl[k]:
            out.append(f"extras[{k!r}]: expected shape {(n,) + decl[k]} (declared), got "
                       f"{np.shape(got[k])}")
    return out


def _geometry_failures(model, kin: Kinematics, state) -> list:
    """The optional geometry protocol, where the model implements it."""
    if not isinstance(model, MicroGeometry):
        return []
    X = np.asarray(model.reference_nodes)
    seg = np.asarray(model.segments)
    out = []
    if X.ndim != 2 or X.shape[1] != 2:
        return [f"reference_nodes: expected shape (N, 2), got {X.shape}"]
    if seg.ndim != 2 or seg.shape[1] != 2 or not np.issubdtype(seg.dtype, np.integer) or \
            (seg.size and (seg.min() < 0 or seg.max() >= len(X))):
        out.append(f"segments: expected (S, 2) integer node indices in [0, {len(X)}), got "
                   f"shape {seg.shape}, dtype {seg.dtype}")
    x = np.asarray(model.node_positions(kin, state))
    if x.shape != (kin.n, len(X), 2):
        out.append(f"node_positions: expected shape {(kin.n, len(X), 2)}, got {x.shape}")
    elif not np.all(np.isfinite(x)):
        out.append("node_positions: expected finite values")
    x0 = np.asarray(model.node_positions(Kinematics(np.eye(2)[None]), model.initial_state(1)))
    if x0.shape != (1, len(X), 2) or not np.allclose(x0[0], X, rtol=0.0, atol=1e-12):
        out.append("node_positions: at F = I from the initial state, expected the reference "
                   "nodes")
    return out


def check_micro_model(model: MicroModel, kin: Kinematics, state=None, *, want: Want | None = None,
                      with_Q: bool | None = None,
                      rtol: float = 1e-5, h: float = 1e-5, check_batch: bool = True,
                      rotation_angle: float = 0.7, check_objectivity: bool | None = None,
                      raise_on_failure: bool = True) -> ConformanceReport:
    """Run the contract checks on ``model`` at the points of ``kin`` (see module docstring).

    Args:
        model: any object following :class:`~.protocol.MicroModel`.
        kin: the kinematics to check at (H optional).
        state: the state to evaluate from (default: ``model.initial_state(kin.n)``); for
            path-dependent models pass a converged state near ``kin``.
        want: alternative way to say whether Q is checked (``want.Q``); tangents are always
            checked.
        with_Q: also check Q and its tangents (default: ``model.supports_Q``).
        rtol: relative tolerance of tangents (to the largest entry), objectivity and batching.
        h: finite-difference step.
        check_batch: also compare batch against one-by-one evaluation.
        check_objectivity: check objectivity (default: the model's ``objective`` attribute,
            True if absent; verification doubles with a fixed body force set it False).
        raise_on_failure: raise AssertionError listing the failures (else just report).

    Returns:
        ConformanceReport with the relative errors measured.
    """
    rep = ConformanceReport()
    if with_Q is None and want is not None:
        with_Q = want.Q
    with_Q = bool(getattr(model, "supports_Q", False)) if with_Q is None else with_Q
    n = kin.n
    init = model.initial_state(n)
    rep.failures += _state_failures("initial_state", init, n)
    if state is None:
        state = init
    else:
        rep.failures += _state_failures("state (passed in)", state, n)
    if rep.failures:          # nothing further can be evaluated from a state that is not one
        if raise_on_failure:
            raise AssertionError("; ".join(rep.failures))
        return rep
    kin0, state0 = _snapshot(kin), _snapshot(state)
    want = Want(tangent=True, Q=with_Q)
    r: MicroResponse = model.evaluate(kin, state, want)
    if not (_same(kin.F, kin0.F) and _same(kin.H, kin0.H)):
        rep.failures.append("evaluate modified the kinematics passed in")
    if not _same(state, state0):
        rep.failures.append("evaluate modified the state passed in")
    rep.failures += _state_failures("response state", r.state, n, like=init)
    shapes = {"P": (n, 2, 2), "dPdF": (n, 2, 2, 2, 2), "converged": (n,), "iterations": (n,),
              "residual": (n,)}
    if with_Q:
        shapes.update(Q=(n, 2), dQdF=(n, 2, 2, 2))
    if kin.H is not None and getattr(model, "supports_H", False):
        shapes["dPdH"] = (n, 2, 2, 2, 2, 2)
        if with_Q:
            shapes["dQdH"] = (n, 2, 2, 2, 2)
    for name, shp in shapes.items():
        a = getattr(r, name)
        if a is None or np.shape(a) != shp:
            rep.failures.append(f"{name}: expected shape {shp}, got {None if a is None else np.shape(a)}")
        elif name not in ("converged", "iterations") and not np.all(np.isfinite(a)):
            rep.failures.append(f"{name}: expected finite values")
    if not np.all(r.converged):
        rep.failures.append(f"not converged at points {np.flatnonzero(~r.converged).tolist()}")
    r_noT = model.evaluate(kin, state, Want(tangent=False, Q=False))
    if r_noT.dPdF is not None or r_noT.Q is not None:
        rep.failures.append("fields not asked for (tangent, Q) must be None")
    rep.failures += _extras_failures(model, kin, state)
    if isinstance(r.state, ArrayState) and r.state.n == n:
        rep.failures += _geometry_failures(model, kin, r.state)
    if rep.failures and raise_on_failure:
        raise AssertionError("; ".join(rep.failures))
    if not isinstance(r.state, ArrayState) or r.state.n != n:
        return rep           # the finite differences below start from the response state
    # tangents against finite differences, from the converged trial state
    fd = fd_tangents(model, kin, r.state, h=h, with_Q=with_Q)
    for name, ref in fd.items():
        got = getattr(r, name)
        if got is None:
            if name in ("dPdH", "dQdH") and not getattr(model, "supports_H", False):
                continue
            rep.failures.append(f"{name}: missing")
            continue
        e = _rel(got, ref)
        rep.errors[name] = e
        if e > rtol:
            rep.failures.append(f"{name}: relative error {e:.2e} against finite differences exceeds {rtol:.1e}")
    if check_objectivity is None:
        check_objectivity = bool(getattr(model, "objective", True))
    # objectivity
    if check_objectivity:
        R = random_rotation(rotation_angle)
        HR = None if kin.H is None else np.einsum("ij,pjKL->piKL", R, kin.H)
        rr = model.evaluate(Kinematics(np.einsum("ij,pjK->piK", R, kin.F), HR), state, Want(False, with_Q))
        e = _rel(rr.P, np.einsum("ij,pjK->piK", R, r.P))
        rep.errors["objectivity_P"] = e
        if e > rtol:
            rep.failures.append(f"objectivity: P(RF) differs from R P(F) by {e:.2e} relative")
        if with_Q:
            e = _rel(rr.Q, np.einsum("ij,pj->pi", R, r.Q)) if np.max(np.abs(r.Q)) > 0 else 0.0
            rep.errors["objectivity_Q"] = e
            if e > rtol:
                rep.failures.append(f"objectivity: Q(RF) differs from R Q(F) by {e:.2e} relative")
    # batch = one by one
    if check_batch and n > 1:
        worst = 0.0
        for p in range(n):
            r1 = model.evaluate(kin.take([p]), state.take([p]), Want(False, with_Q))
            worst = max(worst, _rel(r1.P[0], r.P[p]) if np.max(np.abs(r.P[p])) > 0 else 0.0)
            st1 = _state_failures(f"response state of point {p} alone", r1.state, 1, like=init)
            if not st1 and isinstance(r.state, ArrayState):
                one = r.state.take([p])
                st1 = [f"response state of point {p} alone: array {k!r} has shape "
                       f"{a.shape[1:]} per point, {one.arrays[k].shape[1:]} in the batch"
                       for k, a in r1.state.arrays.items()
                       if k in one.arrays and a.shape[1:] != one.arrays[k].shape[1:]]
            rep.failures += st1[:1]
        rep.errors["batch_vs_single"] = worst
        if worst > rtol:
            rep.failures.append(f"batch evaluation differs from one-by-one by {worst:.2e} relative")
    if rep.failures and raise_on_failure:
        raise AssertionError(str(rep))
    return rep
