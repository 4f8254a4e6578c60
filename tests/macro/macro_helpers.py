"""Shared set-ups of the macro tests (imported by the tests in this folder)."""
from __future__ import annotations

import numpy as np

from fe2_dolfinx.macro.build import build_fe2, rectangle, side_facets
from fe2_dolfinx.macro.problem import Grip
from fe2_dolfinx.macro.solver import LoadPath, StallRule

#: SNES tolerances of the verification runs: absolute 1e-12 on |R| (forces ~1) is ~1e4 eps and
#: the quadratic convergence lands far below it in one more iteration
TIGHT = {"snes_rtol": 1e-14, "snes_atol": 1e-12, "snes_max_it": 25}
#: the stall rule (a production safeguard, tested on its own) off: verification needs full
#: convergence
NO_STALL = StallRule(rtol=0.0)


def strip_grips(msh, ux, uy=0.0):
    """Paper Fig. 2 grips: left clamped, right displaced by (ux, uy)."""
    return [Grip("left", side_facets(msh, "left"), (0.0, 0.0)),
            Grip("right", side_facets(msh, "right"), (ux, uy))]


def setup_strip(comm, model, size=(3.0, 5.0), div=(3, 5), ux=0.9, uy=0.0, use_Q=False,
                use_H=False, prefix="t_", path=LoadPath(initial_step=0.25), snes_options=None,
                stall=None, **kw):
    """The strip of paper Fig. 2 wired for ``model``. Without ``snes_options``: :data:`TIGHT`
    and (without ``stall``) :data:`NO_STALL`; with them, the default stall rule."""
    msh = rectangle(comm, size, div)
    if stall is None:
        stall = NO_STALL if snes_options is None else StallRule()
    return build_fe2(msh, [("all", model, None)], strip_grips(msh, ux, uy), use_Q=use_Q,
                     use_H=use_H, snes_options=dict(TIGHT if snes_options is None else snes_options),
                     load_path=path, prefix=prefix, stall=stall, **kw)


def smooth_field(X, amp=0.05):
    """A smooth, rank-independent displacement field (2, npts) of the coordinates X (3, npts)."""
    x, y = X[0], X[1]
    return np.vstack([amp * np.sin(1.3 * x + 0.4 * y) * (1 + 0.2 * y),
                      amp * np.cos(0.7 * x - 0.9 * y) * x])
