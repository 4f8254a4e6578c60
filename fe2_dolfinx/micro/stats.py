"""Network statistics: orientation tensor (eq. 32), birefringence proxies (eqs. 34-35), stretches.

The array functions are pure and batch-first: node positions ``x`` may be one configuration
(n_nodes, 2) or a batch (n_points, n_nodes, 2) sharing one topology ``segments`` (m, 2); the
results carry the same leading axes. Lengths are in RVE units (the unit square's side).

Pure numpy; never imports dolfinx, petsc4py or mpi4py.
"""
from __future__ import annotations

import logging

import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["orientation_tensor", "birefringence", "segment_stretch", "segment_vectors",
           "network_statistics"]


def segment_vectors(x: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Segment vectors ``x[b] − x[a]``.

    Args:
        x: (..., n_nodes, 2) node positions.
        segments: (m, 2) int node pairs (a, b).

    Returns:
        (..., m, 2) vectors.
    """
    x = np.asarray(x, dtype=np.float64)
    segments = np.asarray(segments)
    return x[..., segments[:, 1], :] - x[..., segments[:, 0], :]


def orientation_tensor(x: np.ndarray, segments: np.ndarray, lengths0: np.ndarray | None = None,
                       *, weight: str = "current") -> tuple[np.ndarray, np.ndarray]:
    """Length-weighted orientation tensor Ω = Σ l_f n_f ⊗ n_f / Σ l_f (eq. 32).

    Args:
        x: (n_nodes, 2) or (n_points, n_nodes, 2) node positions (RVE units).
        segments: (m, 2) int node pairs.
        lengths0: (m,) reference lengths; needed only for ``weight="reference"``.
        weight: ``"current"`` (eq. 32: l_f is the current segment length) or ``"reference"``
            (each segment's current direction weighted by its reference length, i.e. by fibril
            material rather than by current extent).

    Returns:
        (Omega, total_length): Omega (2, 2) or (n_points, 2, 2), symmetric with trace 1;
        total_length () or (n_points,), the current total segment length Σ l_f (whatever the
        weighting). A zero-length segment contributes nothing to Ω.
    """
    d = segment_vectors(x, segments)
    ell = np.hypot(d[..., 0], d[..., 1])
    total = ell.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(ell > 0, 1.0 / ell, 0.0)
    if weight == "current":
        w = inv  # l n⊗n = d⊗d / l
        wsum = total
    elif weight == "reference":
        if lengths0 is None:
            raise InputError("orientation_tensor: weight='reference' expects lengths0, got None")
        L0 = np.asarray(lengths0, dtype=np.float64)
        w = L0 * inv * inv  # L0 n⊗n = L0 d⊗d / l²
        wsum = np.broadcast_to(L0.sum(), total.shape)
    else:
        raise InputError(f"orientation_tensor: weight expected 'current' or 'reference', got {weight!r}")
    Omega = np.einsum("...m,...mi,...mj->...ij", w, d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        Omega = Omega / np.asarray(wsum)[..., None, None]
    return Omega, total


def birefringence(Omega: np.ndarray, total_length, area=1.0, *, form: str = "squared") -> dict:
    """Birefringence proxies from the orientation tensor (eqs. 34-35).

    With principal values Ω1 ≥ Ω2 of Ω:

    * retardation ``gamma = (Ω1 − Ω2) Σl / a`` (eq. 34);
    * extinction angle ``phi`` ∈ [0, π): the direction of Ω1's eigenvector from the x axis
      (``phi = ½ atan2(2 Ω_xy, Ω_xx − Ω_yy)``; for an isotropic Ω it is 0 by convention);
    * components (eq. 35): ``form="squared"`` (default) ``gamma_xx = γ cos²φ``,
      ``gamma_yy = γ sin²φ`` (so γ_yy ≫ γ_xx for φ ≈ 88°, as the paper's results need);
      ``form="cos2"`` the transcript's literal ``γ cos 2φ``, ``γ sin 2φ``.

    Args:
        Omega: (..., 2, 2) symmetric orientation tensors.
        total_length: (...) current total segment lengths Σ l_f (RVE units).
        area: (...) or scalar current RVE area a (RVE units², 1 for the undeformed unit RVE).
        form: ``"squared"`` or ``"cos2"``.

    Returns:
        dict of arrays of shape (...): ``gamma``, ``phi`` (radians), ``phi_deg``, ``gamma_xx``,
        ``gamma_yy``, ``cos_phi``, ``sin_phi``, ``Omega1``, ``Omega2``.
    """
    Omega = np.asarray(Omega, dtype=np.float64)
    if Omega.shape[-2:] != (2, 2):
        raise InputError(f"birefringence: Omega expected shape (..., 2, 2), got {Omega.shape}")
    if form not in ("squared", "cos2"):
        raise InputError(f"birefringence: form expected 'squared' or 'cos2', got {form!r}")
    a, b, c = Omega[..., 0, 0], 0.5 * (Omega[..., 0, 1] + Omega[..., 1, 0]), Omega[..., 1, 1]
    half = 0.5 * (a - c)
    r = np.hypot(half, b)
    mean = 0.5 * (a + c)
    O1, O2 = mean + r, mean - r
    phi = np.mod(0.5 * np.arctan2(2 * b, a - c), np.pi)
    gamma = (O1 - O2) * np.asarray(total_length, dtype=np.float64) / np.asarray(area, dtype=np.float64)
    cph, sph = np.cos(phi), np.sin(phi)
    if form == "squared":
        gxx, gyy = gamma * cph ** 2, gamma * sph ** 2
    else:
        gxx, gyy = gamma * np.cos(2 * phi), gamma * np.sin(2 * phi)
    return {"gamma": gamma, "phi": phi, "phi_deg": np.degrees(phi), "gamma_xx": gxx,
            "gamma_yy": gyy, "cos_phi": cph, "sin_phi": sph, "Omega1": O1, "Omega2": O2}


def segment_stretch(x: np.ndarray, segments: np.ndarray, lengths0: np.ndarray) -> np.ndarray:
    """Segment stretch λ_s = l / l0.

    Args:
        x: (..., n_nodes, 2) current node positions.
        segments: (m, 2) int node pairs.
        lengths0: (m,) reference lengths (> 0).

    Returns:
        (..., m) stretches.
    """
    d = segment_vectors(x, segments)
    return np.hypot(d[..., 0], d[..., 1]) / np.asarray(lengths0, dtype=np.float64)


def network_statistics(net, *, bins: int = 20) -> dict:
    """Summary statistics of a :class:`~fe2_dolfinx.micro.network.Network` (reference state).

    Args:
        net: the network.
        bins: number of bins of the segment length histogram.

    Returns:
        JSON-serialisable dict: ``n_nodes``, ``n_segments``, ``n_boundary``, ``n_interior``,
        ``n_fibrils`` (distinct known fibril ids), ``n_components``, ``total_length`` (Σ l0 in
        RVE units = fibril length per unit RVE area), ``segment_length`` (mean, std, min, max,
        quantiles q05/q25/q50/q75/q95, histogram ``counts`` and ``edges``), ``degree_histogram``
        (list: count of nodes with degree 0, 1, 2, ...), ``mean_degree`` (all nodes),
        ``mean_interior_degree``, ``Omega0`` (2x2 list), ``Omega0_xx``, ``retardation0`` and
        ``extinction_angle0_deg`` (eqs. 34-35 on the reference state, a = 1), ``meta`` keys of
        the generator parameters where present.
    """
    from .clean import connected_parts

    L = net.lengths0
    deg = net.degree
    interior = net.interior
    Omega, total = orientation_tensor(net.nodes, net.segments)
    bi = birefringence(Omega, total)
    counts, edges = np.histogram(L, bins=bins)
    q = np.quantile(L, [0.05, 0.25, 0.5, 0.75, 0.95])
    n_comp, _ = connected_parts(net.n_nodes, net.segments)
    fib = net.fibril[net.fibril >= 0]
    out = {
        "n_nodes": net.n_nodes,
        "n_segments": net.n_segments,
        "n_boundary": int(len(net.boundary)),
        "n_interior": int(len(interior)),
        "n_fibrils": int(len(np.unique(fib))) if len(fib) else None,
        "n_components": n_comp,
        "total_length": float(total),
        "segment_length": {
            "mean": float(L.mean()), "std": float(L.std()), "min": float(L.min()),
            "max": float(L.max()), "q05": float(q[0]), "q25": float(q[1]), "q50": float(q[2]),
            "q75": float(q[3]), "q95": float(q[4]),
            "counts": counts.tolist(), "edges": edges.tolist(),
        },
        "degree_histogram": np.bincount(deg).tolist(),
        "mean_degree": float(deg.mean()),
        "mean_interior_degree": float(deg[interior].mean()) if len(interior) else None,
        "Omega0": Omega.tolist(),
        "Omega0_xx": float(Omega[0, 0]),
        "retardation0": float(bi["gamma"]),
        "extinction_angle0_deg": float(bi["phi_deg"]),
    }
    for key in ("generator", "n_fibrils", "kappa", "mean_angle_deg", "seed"):
        if key in net.meta:
            out.setdefault("generator_params", {})[key] = net.meta[key]
    return out
