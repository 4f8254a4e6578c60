"""An example fe2-dolfinx plug-in: micro models installed as a package, found by entry point.

* :class:`~.models.YeohPoint`: a closed-form compressible 2-D Yeoh point model (a small
  hyperelastic micro model written from scratch against the protocol).
* :class:`~.models.SoftplusLaw`: a custom fibril law, used on fe2-dolfinx's own network RVE
  (:class:`fe2_dolfinx.micro.rve.NetworkRVE`).

The factories registered in ``pyproject.toml`` are :func:`~.models.make_yeoh` and
:func:`~.models.make_softplus_network`.
"""
__version__ = "0.1.0"
