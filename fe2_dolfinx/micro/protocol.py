"""The micro-model contract: the one narrow protocol between the macro solver and any micro model.

Everything the macro side (:mod:`fe2_dolfinx.macro`) knows about a micro model is written here,
and :func:`~.conformance.check_micro_model` tests all of it. A micro model maps the local macro
kinematics at many Gauss points to averaged stresses, the body-force term Q, their derivatives
and a trial state. The contract (``docs/micro_models.md``):

* **Batch-first.** One call evaluates ``n`` points; arrays are point-major (leading axis ``n``).
* **Pure.** ``evaluate`` mutates nothing it is given (not ``kin``, not ``state``); it returns a new
  trial state. The caller (the macro coupler) decides whether to commit it (keep it for the next
  load step) or roll back (keep the old one).
* **The state is an** :class:`ArrayState`: a point-major bundle of named numpy arrays (empty for
  a model without history). The macro side splits, merges, sends and saves states only through
  its operations (``n``, ``arrays``, ``take``, ``replaced``, ``concatenate``): checkpoints,
  sharing and balancing across ranks all work for any model whose state is one.
* **Failures reported, not raised.** A point whose micro problem does not converge gets
  ``converged[p] = False``; its outputs are still finite arrays of the right shape (their values
  are meaningless). ``evaluate`` raises only for programming errors (wrong shapes).
* **Ask only for what you need.** :class:`Want` says whether tangents, Q, and the diagnostic
  extras (orientation tensor, birefringence proxies) are needed; fields not asked for are ``None``.
* **Extras are declared.** A model that returns extras lists them in ``extra_shapes`` (key ->
  per-point shape); :func:`extra_shapes` reads it (empty when absent).
* **Optional geometry.** A model whose points carry a drawable micromesh implements
  :class:`MicroGeometry` (reference nodes, segments, node positions for given kinematics and
  state); the micromesh snapshots use it.

Index conventions (see ``docs/theory.md``): ``F[p, i, J] = dx_i/dX_J``; ``P[p, i, J]`` first
Piola stress, force index first (``P N`` is the traction on a reference face of normal ``N``);
``H[p, i, J, K] = d^2 u_i / dX_J dX_K`` (symmetric in J, K); ``dPdF[p, i, J, k, L] = dP_iJ/dF_kL``;
``dPdH[p, i, J, k, L, M] = dP_iJ/dH_kLM`` (with H_kLM and H_kML varied together, i.e. the
derivative along symmetric perturbations, stored symmetrised in L, M);
``Q[p, i]`` the averaging body-force term in the macro balance ``Div P - Q = 0``.

Units: P in force per length (2-D membrane stress, force unit of the fibril law per macro length
unit), Q in force per area, H in 1/length (macro length unit).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Want", "Kinematics", "MicroResponse", "MicroModel", "ArrayState", "State",
           "MicroGeometry", "extra_shapes", "cauchy_stress"]


@dataclass(frozen=True)
class Want:
    """What the caller needs from one :meth:`MicroModel.evaluate` call.

    Attributes:
        tangent: compute dP/dF (and dQ/dF, dP/dH, dQ/dH where Q / H are in play).
        Q: compute the body-force term Q (needs the model's averaging length).
        extras: compute diagnostic extras (orientation tensor, birefringence proxies, Cauchy
            stress); costs little but is not needed inside Newton iterations.
    """

    tangent: bool = True
    Q: bool = False
    extras: bool = False



@dataclass(frozen=True)
class Kinematics:
    """Local macro kinematics at ``n`` points.

    Attributes:
        F: (n, 2, 2) deformation gradient, ``F[p, i, J] = dx_i / dX_J``.
        H: optional (n, 2, 2, 2) second gradient of the macro displacement,
            ``H[p, i, J, K] = d^2 u_i / dX_J dX_K`` in 1/length (for bilinear quads the
            element's bilinear mode). ``None``: the RVE boundary follows F only (affine drive).
    """

    F: np.ndarray
    H: np.ndarray | None = None

    def __post_init__(self):
        F = np.asarray(self.F, dtype=float)
        if F.ndim != 3 or F.shape[1:] != (2, 2):
            raise ValueError(f"Kinematics.F: expected shape (n, 2, 2), got {F.shape}")
        object.__setattr__(self, "F", F)
        if self.H is not None:
            H = np.asarray(self.H, dtype=float)
            if H.shape != (F.shape[0], 2, 2, 2):
                raise ValueError(
                    f"Kinematics.H: expected shape ({F.shape[0]}, 2, 2, 2), got {H.shape}")
            object.__setattr__(self, "H", H)

    @property
    def n(self) -> int:
        """Number of points."""
        return self.F.shape[0]

    def take(self, idx) -> "Kinematics":
        """The kinematics of a subset of points (index array or boolean mask)."""
        return Kinematics(self.F[idx], None if self.H is None else self.H[idx])


@dataclass(frozen=True)
class ArrayState:
    """A point-major bundle of named arrays: the micro state of the contract.

    Every array has the number of points as its leading axis; its trailing shape is the
    model's business (node positions, drive, sensitivities, ...). Models that keep no history
    use an empty bundle with ``n`` set. The operations below are all the macro side uses: it
    never looks inside the arrays. Trailing shapes of one array may grow along a load path
    (the network RVE's sensitivities gain columns with the first H drive); :meth:`replaced` and
    :meth:`concatenate` pad the smaller ones with zeros.

    Attributes:
        n: number of points.
        arrays: name -> (n, ...) numpy array.
    """

    n: int
    arrays: dict = field(default_factory=dict)

    def __post_init__(self):
        for k, a in self.arrays.items():
            if not isinstance(a, np.ndarray) or a.ndim == 0:
                raise ValueError(f"ArrayState[{k!r}]: expected a numpy array with a leading "
                                 f"axis of {self.n} points, got {type(a).__name__}")
            if a.shape[0] != self.n:
                raise ValueError(f"ArrayState[{k!r}]: expected leading axis {self.n}, "
                                 f"got shape {a.shape}")

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def take(self, idx) -> "ArrayState":
        """A new state holding the selected points (copies; index array or boolean mask)."""
        idx = np.asarray(idx)
        n = int(idx.sum()) if idx.dtype == bool else len(idx)
        return ArrayState(n, {k: a[idx].copy() for k, a in self.arrays.items()})

    def replaced(self, idx, other: "ArrayState") -> "ArrayState":
        """A new state equal to this one with the points ``idx`` taken from ``other`` (which
        holds ``len(idx)`` points with the same array names)."""
        out = {}
        for k, a in self.arrays.items():
            b = other.arrays[k]
            if a.shape[1:] != b.shape[1:]:
                shape = tuple(np.maximum(a.shape[1:], b.shape[1:]))
                a, b = _padded(a, shape), _padded(b, shape)
            else:
                a = a.copy()
            a[idx] = b
            out[k] = a
        return ArrayState(self.n, out)

    @classmethod
    def concatenate(cls, parts: list) -> "ArrayState":
        """One state holding the points of ``parts`` in order (same array names)."""
        parts = [p for p in parts if p is not None]
        n = sum(p.n for p in parts)
        names = sorted(parts[0].arrays) if parts else []
        out = {}
        for k in names:
            arrs = [p.arrays[k] for p in parts]
            shape = tuple(np.max([a.shape[1:] for a in arrs], axis=0)) if arrs[0].ndim > 1 else ()
            if all(a.shape[1:] == shape for a in arrs):
                out[k] = np.concatenate(arrs) if len(arrs) > 1 else arrs[0].copy()
            else:
                out[k] = np.concatenate([_padded(a, shape) for a in arrs])
        return cls(n, out)

    @property
    def nbytes(self) -> int:
        """Total bytes held."""
        return int(sum(a.nbytes for a in self.arrays.values()))


def _padded(a: np.ndarray, shape: tuple) -> np.ndarray:
    """A copy of ``a`` with its trailing axes grown to ``shape``, zero-filled."""
    out = np.zeros((len(a),) + tuple(shape), dtype=a.dtype)
    out[(slice(None),) + tuple(slice(0, s) for s in a.shape[1:])] = a
    return out


#: the state type of the contract (an alias: a model's state *is* an :class:`ArrayState`)
State = ArrayState


@dataclass
class MicroResponse:
    """What a micro model returns for ``n`` points (fields not asked for are ``None``).

    Attributes:
        P: (n, 2, 2) first Piola stress.
        state: the trial state after this evaluation, an :class:`ArrayState` of n points
            (the caller commits or discards it).
        converged: (n,) bool, whether each point's micro problem converged.
        iterations: (n,) int, micro iterations used per point (0 for closed-form models).
        residual: (n,) float, final scaled micro residual per point (0 for closed-form models).
        dPdF: (n, 2, 2, 2, 2) or None.
        Q: (n, 2) or None.
        dQdF: (n, 2, 2, 2) or None, ``dQdF[p, i, k, L] = dQ_i / dF_kL``.
        dPdH: (n, 2, 2, 2, 2, 2) or None.
        dQdH: (n, 2, 2, 2, 2) or None, ``dQdH[p, i, k, L, M] = dQ_i / dH_kLM``.
        stable: (n,) bool or None, whether the equilibrium found is stable (where the model
            can tell and it was asked for); None if not assessed.
        failure: (n,) str array or None: why a point failed or is unstable ("" where fine;
            for example "stalled residual", "iteration cap", "invalid state: a segment passed
            its angular neighbour", "lost stability"); None if the model does not say.
        extras: dict of point-major diagnostic arrays (for example ``"Omega"`` (n, 2, 2),
            ``"gamma"``, ``"gamma_xx"``, ``"gamma_yy"``, ``"phi"`` (n,), ``"cauchy"`` (n, 2, 2)).
        info: dict of scalars about the call (timings, counts) for logging and provenance.
    """

    P: np.ndarray
    state: Any
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    dPdF: np.ndarray | None = None
    Q: np.ndarray | None = None
    dQdF: np.ndarray | None = None
    dPdH: np.ndarray | None = None
    dQdH: np.ndarray | None = None
    stable: np.ndarray | None = None
    failure: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.P.shape[0]


@runtime_checkable
class MicroModel(Protocol):
    """A batch-first, pure micro model.

    Implementers: return arrays of the documented shapes; never mutate the inputs; report failed
    points through ``converged`` (never raise for a hard point); honour ``want`` (skip work not
    asked for and return ``None`` there). ``supports_Q`` / ``supports_H`` say whether the model
    can use the second gradient H and produce Q; a model that cannot must ignore ``kin.H`` and
    return ``Q = 0`` when asked. The state (``initial_state`` and ``MicroResponse.state``) is an
    :class:`ArrayState` of as many points as were asked for.

    Optional attributes: ``extra_shapes`` (dict: extras key -> per-point shape, e.g.
    ``{"Omega": (2, 2), "gamma": ()}``; required when the model returns extras), ``objective``
    (False for verification doubles that are not objective; the conformance check then skips
    objectivity), ``spec`` (set by the registry).
    """

    name: str
    supports_Q: bool
    supports_H: bool

    def initial_state(self, n_points: int) -> ArrayState:
        """The state of ``n_points`` undeformed points."""
        ...

    def evaluate(self, kin: Kinematics, state: ArrayState, want: Want = Want()) -> MicroResponse:
        """Evaluate all points of ``kin`` from ``state``. Pure; not collective."""
        ...


@runtime_checkable
class MicroGeometry(Protocol):
    """Optional: the drawable micromesh of a model's points (one micromesh for all points).

    Attributes:
        reference_nodes: (N, 2) node positions in the reference RVE (the unit square, centre
            (½, ½), RVE units).
        segments: (S, 2) int node pairs of the segments (fibrils between crosslinks).
    """

    reference_nodes: np.ndarray
    segments: np.ndarray

    def node_positions(self, kin: Kinematics, state: ArrayState) -> np.ndarray:
        """(n, N, 2) deformed node positions of ``kin.n`` points whose state is ``state`` (a
        converged state at ``kin``: a committed or trial state). Pure; not collective."""
        ...


def extra_shapes(model) -> dict:
    """The model's declared extras: key -> per-point shape tuple (empty if it declares none)."""
    return {k: tuple(v) for k, v in (getattr(model, "extra_shapes", None) or {}).items()}


def cauchy_stress(P: np.ndarray, F: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
    """The 2-D (membrane) Cauchy stress ``σ = P Fᵀ / J`` (n, 2, 2) of P, F (n, 2, 2).

    Args:
        J: det F (n,), if already known (default: ``np.linalg.det(F)``).
    """
    if J is None:
        J = np.linalg.det(F)
    return np.einsum("piJ,pkJ->pik", P, F) / J[:, None, None]
