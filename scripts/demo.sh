#!/usr/bin/env bash
# The main job of fe2-dolfinx: what `make demo` and the container's default command run.
#
# For now (until the FE² solver lands) it is the environment report plus a small dolfinx solve
# with a known answer (fe2_dolfinx/macro/smoke.py), serially and with 2 MPI ranks.
# To change the main job, edit the steps below (or override DEMO_CMD in `make demo DEMO_CMD=...`).
#
# Python: $FE2_PYTHON, else the repository's .venv, else /usr/bin/python3 (the container).
# Outputs go to ./out/ (relative to the working directory). MPI ranks: $FE2_NP (default 2).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ -n "${FE2_PYTHON:-}" ]]; then
    PY="$FE2_PYTHON"
elif [[ -x "$HERE/.venv/bin/python" ]]; then
    PY="$HERE/.venv/bin/python"
else
    PY=/usr/bin/python3
fi
NP="${FE2_NP:-2}"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

step() { echo; echo "== $*"; }

step "fe2 doctor"
"$PY" -m fe2_dolfinx.cli doctor

step "mpirun -n $NP fe2 doctor"
mpirun -n "$NP" "$PY" -m fe2_dolfinx.cli doctor | grep -E '^(fe2-dolfinx|  MPI|status)'

step "smoke solve (serial): neo-Hooke patch test"
"$PY" -m fe2_dolfinx.macro.smoke --out out/smoke

step "smoke solve (mpirun -n $NP)"
mpirun -n "$NP" "$PY" -m fe2_dolfinx.macro.smoke --out out/smoke_np"$NP"

echo
echo "demo: OK"
