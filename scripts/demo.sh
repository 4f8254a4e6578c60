#!/usr/bin/env bash
# The main job of fe2-dolfinx: what `make demo` and the container's default command run.
#
# It is scene 2 of the paper (Chandran & Barocas, Case 2: the cross-loaded tissue equivalent) at
# a reduced default size that finishes in a few minutes on 2 cores (demos/demo_case2.py), after
# the environment report. Full paper resolution (9 x 15 quads, 500 fibrils): DEMO_ARGS=--full
# (or `make demo FULL=1`). Other flags of the demo (--mesh NX NY, --fibrils N, --rotation ...)
# go in DEMO_ARGS too. To change the main job, edit the steps below (or override DEMO_CMD in
# `make demo DEMO_CMD=...`).
#
# Python: $FE2_PYTHON, else the repository's .venv, else /usr/bin/python3 (the container).
# Outputs go to ./out/case2/ (relative to the working directory): XDMF fields, forces.csv,
# run.json, snapshots/, the PNG figures and demo_summary.json. MPI ranks: $FE2_NP (default 2).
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

# shellcheck disable=SC2086
step "scene 2 (Case 2), mpirun -n $NP demos/demo_case2.py ${DEMO_ARGS:-}"
mpirun -n "$NP" "$PY" "$HERE/demos/demo_case2.py" --out out/case2 ${DEMO_ARGS:-}

echo
echo "demo: OK"
