"""``python -m fe2_dolfinx.cli`` is the same as the ``fe2`` command."""
from . import main

raise SystemExit(main())
