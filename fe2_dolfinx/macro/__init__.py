"""The macro side: dolfinx quadrature fields, the UFL weak form with Q, SNES, MPI.

Modules: ``_compat`` (dolfinx version shims), ``quadrature`` (the rule and its spaces),
``forms`` (residual and Jacobian), ``coupling`` (micro evaluation at owned Gauss points, trial
and committed state), ``problem`` (grips, SNES callbacks, reactions), ``solver`` (SNES and load
stepping), ``io`` (XDMF / CSV / JSON output), ``build`` (wiring a run), ``reference`` (a plain
UFL hyperelastic problem for verification). Uses micro models only through
:mod:`fe2_dolfinx.micro.protocol`.
"""
