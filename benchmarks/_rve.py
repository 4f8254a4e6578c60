"""Scene 2's 500-fibril network RVE, converged near ``F0 = diag(1.05, 0.99)``: the micro
workload shared by ``bench_cores.py`` and ``bench_ldl.py`` (scene 2's law: von Mises κ = 0.3
about 88°, seed 1, cleaned with merge_tol = 1e-3; exponential law α = 40, β = 6, cap at macro
stretch + 0.05, energy rotation, averaging length 0.1)."""
from __future__ import annotations

import numpy as np

F0 = np.array([[1.05, 0.0], [0.0, 0.99]])


def scene2_rve(fibrils: int = 500, K: float = 0.005):
    """(model, state, want): the compiled RVE, its converged state at F0 with the bilinear mode
    off (one point), and the request of a warm step with tangent (P, Q, tangents)."""
    from fe2_dolfinx.micro.clean import clean_network
    from fe2_dolfinx.micro.generate import generate_network
    from fe2_dolfinx.micro.laws import AngularSpring, ExponentialLaw
    from fe2_dolfinx.micro.protocol import Kinematics, Want
    from fe2_dolfinx.micro.rve import NetworkRVE
    net, _ = clean_network(generate_network(fibrils, 0.3, 88.0, 1), merge_tol=1e-3)
    m = NetworkRVE(net, law=ExponentialLaw(alpha=40.0, beta=6.0), angular=AngularSpring(K=K),
                   rotation="energy", cap="macro", averaging_length=0.1, backend="numba")
    want = Want(tangent=True, Q=True)
    kin = Kinematics(F0[None], np.zeros((1, 2, 2, 2)))
    r = m.evaluate(kin, m.initial_state(1), Want(tangent=False))
    r = m.evaluate(kin, r.state, want)
    return m, r.state, want
