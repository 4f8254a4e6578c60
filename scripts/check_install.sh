#!/usr/bin/env bash
# The install check of `make test`: fe2-dolfinx as a user installs it, not as the tests see it.
#
#   scripts/check_install.sh             (make test-install; part of make test)
#
# 1. builds wheels of the project and of the example plug-in (examples/plugin) from a clean copy
#    of the source tree (tracked and not-ignored files only, so no stale build/ leaks in);
# 2. installs both, non-editable, into a fresh venv made with
#    `/usr/bin/python3 -m venv --system-site-packages` (pip --no-deps --no-index: no network);
# 3. from an empty working folder (nothing of the source tree importable):
#    - the packaged gmsh scene `strip_gmsh`: `fe2 run strip_gmsh --check` and a tiny run (its
#      mesh is package data);
#    - `fe2 doctor` lists the plug-in's models with their package and version;
#    - the plug-in's own tests (the conformance check) against the installed plug-in;
#    - the plug-in's scene by `fe2 run`, serially and under `mpirun -n 2` (no wrapper script),
#      with the same forces, and run.json naming the package that provided each region's model.
# Exit status 0 only if all of that passed. Takes about half a minute with a warm JIT cache.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY=/usr/bin/python3
NP="${NP:-2}"
if [[ "$(id -u)" -eq 0 ]]; then
    export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
# an outer venv or PYTHONPATH must not leak into the fresh one
unset PYTHONPATH VIRTUAL_ENV FE2_PYTHON PYTHONHOME || true

WORK="$(mktemp -d "${TMPDIR:-/tmp}/fe2-install-check.XXXXXX")"
trap 'rm -rf "$WORK"' EXIT
# numba's cache is keyed by the source path, which is new each time: keep it out of ~/.cache
export NUMBA_CACHE_DIR="$WORK/numba-cache"
T0=$SECONDS
say() { echo "check_install: [$((SECONDS - T0)) s] $*"; }
fail() { echo "check_install: FAILED: $*" >&2; exit 1; }

say "clean copy of the source tree in $WORK/src"
mkdir -p "$WORK/src"
if git -C "$REPO" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    (cd "$REPO" && git ls-files -z --cached --others --exclude-standard \
        | xargs -0 -I{} sh -c '[ -e "{}" ] && printf "%s\0" "{}"' \
        | tar --null -T - -cf -) | tar -xf - -C "$WORK/src"
else
    tar -C "$REPO" --exclude=.venv --exclude=build --exclude='*.egg-info' --exclude='out*' \
        --exclude=.git -cf - . | tar -xf - -C "$WORK/src"
fi

say "building wheels (fe2-dolfinx, examples/plugin)"
for d in "$WORK/src" "$WORK/src/examples/plugin"; do
    "$PY" -m pip wheel --quiet --no-deps --no-build-isolation --no-index -w "$WORK/wheels" "$d"
done
ls "$WORK/wheels"
WHEEL="$(ls "$WORK"/wheels/fe2_dolfinx-*.whl)"
"$PY" - "$WHEEL" <<'EOF'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["fe2_dolfinx/meshes/strip_3x5.msh", "fe2_dolfinx/meshes/strip_3x5.geo",
        "fe2_dolfinx/scenes/strip_gmsh.toml", "fe2_dolfinx/scenes/studies/case1_rve.toml"]
missing = [n for n in need if n not in names]
sys.exit(f"check_install: FAILED: the wheel lacks package data {missing}" if missing else 0)
EOF

say "fresh venv (--system-site-packages), non-editable installs"
"$PY" -m venv --system-site-packages "$WORK/venv"
V="$WORK/venv/bin"
"$V/python" -m pip install --quiet --no-deps --no-index "$WORK"/wheels/*.whl
mkdir -p "$WORK/run"
cd "$WORK/run"                      # nothing of the source tree on sys.path from here on
where="$("$V/python" -c 'import fe2_dolfinx, fe2_plugin_example; print(fe2_dolfinx.__file__); print(fe2_plugin_example.__file__)')"
echo "$where"
grep -q "^$WORK/venv/lib/" <<<"$where" || fail "fe2_dolfinx was not imported from the fresh venv"
[[ "$(grep -c "^$WORK/venv/lib/" <<<"$where")" -eq 2 ]] \
    || fail "the plug-in was not imported from the fresh venv"

say "packaged gmsh scene: fe2 run strip_gmsh --check, then a tiny run"
"$V/fe2" -q run strip_gmsh --check
"$V/fe2" -q run strip_gmsh --out strip
[[ "$(wc -l < strip/forces.csv)" -eq 3 ]] || fail "strip_gmsh: expected 2 load steps in forces.csv"

say "fe2 doctor lists the plug-in's models"
"$V/fe2" doctor > doctor.txt || { cat doctor.txt; fail "fe2 doctor"; }
grep -E "example-(yeoh|softplus-network)" doctor.txt
for m in example-yeoh example-softplus-network; do
    grep -E "$m .*fe2-plugin-example 0\.1\.0" doctor.txt >/dev/null \
        || { cat doctor.txt; fail "fe2 doctor does not list $m with its package and version"; }
done

say "the plug-in's tests (conformance check) against the installed plug-in"
"$V/python" -m pytest -q -p no:cacheprovider "$WORK/src/examples/plugin/tests"

SCENE="$WORK/src/examples/plugin/scenes/plugin_strip.toml"
say "fe2 run the plug-in's scene (serial)"
"$V/fe2" -q run "$SCENE" --out plugin_np1
say "mpirun -n $NP fe2 run the plug-in's scene"
mpirun -n "$NP" "$V/fe2" -q run "$SCENE" --out "plugin_np$NP"
"$V/python" - "plugin_np1" "plugin_np$NP" <<'EOF'
import csv, json, sys
a, b = ([r for r in csv.DictReader(open(f"{d}/forces.csv"))] for d in sys.argv[1:3])
assert len(a) == len(b) >= 2, (len(a), len(b))
for ra, rb in zip(a, b):
    for k in ("right_Rx", "left_Rx"):
        x, y = float(ra[k]), float(rb[k])
        # same problem on 1 and 2 ranks: equal to the macro solver's tolerance (1e-9 relative)
        assert abs(x - y) <= 1e-8 * max(abs(x), 1e-12), (k, x, y)
run = json.load(open(f"{sys.argv[2]}/run.json"))
prov = {m["region"]: m["provider"] for m in run["scene"]["models"]}
assert run["status"] == "completed", run["status"]
for region in ("yeoh", "fibres"):
    p = prov[region]
    assert (p["source"], p["package"], p["version"]) == ("entry point", "fe2-plugin-example",
                                                         "0.1.0"), p
print(f"plug-in scene: {len(a)} steps, right_Rx {float(a[-1]['right_Rx']):.6g} "
      f"(1 rank) = {float(b[-1]['right_Rx']):.6g} ({sys.argv[2][-1]} ranks); providers {prov}")
EOF
say "passed"
