"""Scene files -> FE² runs. ``load_scene`` validates (no dolfinx import); ``run_scene`` runs.

Packaged scenes are the ``*.toml`` files of this folder (``fe2 run case2_small``).
"""
from .schema import Scene, apply_override, load_scene, parse_scene

__all__ = ["Scene", "load_scene", "parse_scene", "apply_override", "run_scene",
           "packaged_scenes"]


def packaged_scenes() -> list[str]:
    """Names of the scene files shipped in the package."""
    from pathlib import Path
    return sorted(p.stem for p in Path(__file__).resolve().parent.glob("*.toml"))


def run_scene(scene, comm, outdir=None):
    """Run a validated scene (see :func:`fe2_dolfinx.scenes.runner.run_scene`). Collective."""
    from .runner import run_scene as _run
    return _run(scene, comm, outdir)
