"""Residual and Jacobian forms of the macro balance from the quadrature fields.

Macro balance (paper eq. 12): ``Div P - Q = 0`` in the reference domain A. Multiplying by ``-v``
and integrating by parts (traction-free edges, Dirichlet grips)::

    R(u; v)  = ∫_A P : ∇v dA + ∫_A Q · v dA
    K(du; v) = ∫ (dPdF : ∇du) : ∇v + ∫ (dPdH ⋮ ∇∇du) : ∇v + ∫ (dQdF : ∇du) · v + ∫ (dQdH ⋮ ∇∇du) · v

Q enters with a plus sign (it acts like a body force b = -Q; see docs/theory.md). The Jacobian
is built from the tangent fields, never by differentiating the quadrature coefficients. The H
terms appear only in higher-order mode, the Q terms only when Q is on.

Flat layouts (row-major, matching ``np.reshape`` of the point-major micro arrays):
P (4) ``[2i+J]``; dPdF (16) ``[8i+4J+2k+L]``; Q (2); dQdF (8) ``[4i+2k+L]``;
dPdH (32) ``[16i+8J+4k+2L+M]``; dQdH (16) ``[8i+4k+2L+M]``.
"""
from __future__ import annotations

import numpy as np
import ufl

from .quadrature import FIELD_SIZES, QuadratureRule

__all__ = ["as_tensor_flat", "make_fields", "residual_form", "jacobian_form", "FIELD_SHAPES"]

#: tensor shape (per point) of each quadrature field
FIELD_SHAPES = {"P": (2, 2), "dPdF": (2, 2, 2, 2), "Q": (2,), "dQdF": (2, 2, 2),
                "dPdH": (2, 2, 2, 2, 2), "dQdH": (2, 2, 2, 2)}


def as_tensor_flat(f, shape: tuple):
    """A UFL tensor of ``shape`` whose entries are the row-major components of the flat ``f``."""
    strides = [int(np.prod(shape[d + 1:])) for d in range(len(shape))]

    def build(d, offset):
        if d == len(shape):
            return f[offset]
        return [build(d + 1, offset + n * strides[d]) for n in range(shape[d])]

    if len(shape) == 1:
        return ufl.as_vector(build(0, 0))
    return ufl.as_tensor(build(0, 0))


def make_fields(rule: QuadratureRule, use_Q: bool, use_H: bool) -> dict:
    """Create the quadrature fields the scene needs. Collective (same order on every rank).

    Returns:
        dict name -> dolfinx Function on the quadrature space of :data:`FIELD_SIZES` [name]:
        always ``P``, ``dPdF``; with Q ``Q``, ``dQdF``; with H ``dPdH`` (and ``dQdH`` with Q).
    """
    names = ["P", "dPdF"]
    if use_Q:
        names += ["Q", "dQdF"]
    if use_H:
        names += ["dPdH"] + (["dQdH"] if use_Q else [])
    return {n: rule.function(FIELD_SIZES[n], name=n + "_q") for n in names}


def residual_form(u, v, fields: dict, rule: QuadratureRule):
    """R(u; v) = ∫ P:∇v dA (+ ∫ Q·v dA when the Q field exists). ``u`` unused (fields carry it)."""
    P = as_tensor_flat(fields["P"], FIELD_SHAPES["P"])
    R = ufl.inner(P, ufl.grad(v)) * rule.dx
    if "Q" in fields:
        R += ufl.dot(as_tensor_flat(fields["Q"], (2,)), v) * rule.dx
    return R


def jacobian_form(du, v, fields: dict, rule: QuadratureRule, q_tangent: bool = True):
    """K(du; v) from the tangent fields present in ``fields`` (see module docstring).

    ``q_tangent=False`` leaves out the dQ/dF and dQ/dH terms: an experimental switch (an
    inconsistent Jacobian), kept only to measure what Q's tangent does to Newton convergence
    (``tests/macro/test_network_fe2.py``).
    """
    i, J, k, L, M = ufl.indices(5)
    gdu, gv = ufl.grad(du), ufl.grad(v)
    A = as_tensor_flat(fields["dPdF"], FIELD_SHAPES["dPdF"])
    K = A[i, J, k, L] * gdu[k, L] * gv[i, J] * rule.dx
    if "dPdH" in fields or "dQdH" in fields:
        hdu = ufl.grad(ufl.grad(du))
    if "dPdH" in fields:
        B = as_tensor_flat(fields["dPdH"], FIELD_SHAPES["dPdH"])
        K += B[i, J, k, L, M] * hdu[k, L, M] * gv[i, J] * rule.dx
    if "dQdF" in fields and q_tangent:
        C = as_tensor_flat(fields["dQdF"], FIELD_SHAPES["dQdF"])
        K += C[i, k, L] * gdu[k, L] * v[i] * rule.dx
    if "dQdH" in fields and q_tangent:
        D = as_tensor_flat(fields["dQdH"], FIELD_SHAPES["dQdH"])
        K += D[i, k, L, M] * hdu[k, L, M] * v[i] * rule.dx
    return K
