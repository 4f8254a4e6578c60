#!/usr/bin/env bash
# Install what fe2-dolfinx needs on Debian 12 (bookworm), and nothing that is already there.
#
#   scripts/bootstrap.sh                 apt packages (if missing) + .venv with the project (if stale)
#                                        + the micro engine's compiled kernels in numba's cache
#   scripts/bootstrap.sh --system-only   apt packages only (used by the Dockerfile and .ci/run)
#
# Step 1 asks dpkg-query which of the packages below are installed and calls
# `apt-get update && apt-get install` only when some are missing (needs root, or sudo).
# Step 2 makes .venv from /usr/bin/python3 with --system-site-packages (so dolfinx, petsc4py,
# mpi4py and numpy come from Debian, never from pip) and installs the project into it in
# editable mode, without network: `pip install --no-deps --no-build-isolation --no-index -e .`.
# It is redone only when .venv/bin/fe2 is missing or pyproject.toml changed.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SYSTEM_ONLY=0
for arg in "$@"; do
    case "$arg" in
        --system-only) SYSTEM_ONLY=1 ;;
        -h|--help) sed -n '2,12p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "bootstrap: unknown argument: $arg" >&2; exit 2 ;;
    esac
done

# The Debian packages (one list, also used by the Dockerfile through this script).
APT_PACKAGES=(
    python3-dolfinx python3-dolfinx-real   # dolfinx 0.5.2 (pulls ufl, basix, ffcx, PETSc, OpenMPI)
    python3-petsc4py python3-mpi4py
    python3-numpy python3-scipy python3-matplotlib
    python3-numba                         # the compiled micro engine (numpy reference without it)
    python3-gmsh gmsh python3-meshio python3-h5py python3-tqdm
    python3-pytest python3-hypothesis
    python3-venv python3-pip python3-setuptools
    openmpi-bin gcc make git              # mpirun; the C compiler used by the JIT; make
)

log() { echo "bootstrap: $*"; }

missing_packages() {
    # Prints the packages of APT_PACKAGES that are not installed ("ii" status).
    local status
    status="$(dpkg-query -W -f='${Package} ${db:Status-Abbrev}\n' "${APT_PACKAGES[@]}" 2>/dev/null || true)"
    local p
    for p in "${APT_PACKAGES[@]}"; do
        if ! grep -qE "^${p} ii" <<<"$status"; then
            echo "$p"
        fi
    done
}

install_system() {
    if ! command -v dpkg-query >/dev/null 2>&1; then
        log "dpkg-query not found: this script supports Debian 12 (bookworm) only." >&2
        exit 1
    fi
    local missing
    missing="$(missing_packages | tr '\n' ' ')"
    if [[ -z "${missing// /}" ]]; then
        log "apt packages: all ${#APT_PACKAGES[@]} present"
        return 0
    fi
    log "apt packages missing: $missing"
    local SUDO=()
    if [[ "$(id -u)" -ne 0 ]]; then
        if command -v sudo >/dev/null 2>&1; then
            SUDO=(sudo)
        else
            log "not root and no sudo: install them with: apt-get install $missing" >&2
            exit 1
        fi
    fi
    export DEBIAN_FRONTEND=noninteractive
    "${SUDO[@]}" apt-get update
    # shellcheck disable=SC2086
    "${SUDO[@]}" apt-get install -y --no-install-recommends $missing
    missing="$(missing_packages | tr '\n' ' ')"
    if [[ -n "${missing// /}" ]]; then
        log "still missing after apt-get install: $missing" >&2
        exit 1
    fi
}

install_venv() {
    local venv="$REPO/.venv"
    local stamp="$venv/.fe2-bootstrap"
    local want
    want="$(sha256sum "$REPO/pyproject.toml" | cut -d' ' -f1)"
    # A venv made from another interpreter (e.g. a pyenv python) cannot see Debian's packages.
    if [[ -f "$venv/pyvenv.cfg" ]] && ! grep -qE '^home = /usr/bin$' "$venv/pyvenv.cfg"; then
        log ".venv was not made from /usr/bin/python3: recreating it"
        rm -rf "$venv"
    fi
    if [[ -x "$venv/bin/fe2" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
        log ".venv up to date ($venv)"
        return 0
    fi
    if [[ ! -x "$venv/bin/python" ]]; then
        log "creating $venv from /usr/bin/python3 (system site packages)"
        /usr/bin/python3 -m venv --system-site-packages "$venv"
    fi
    log "installing fe2-dolfinx into .venv (editable, no deps, no network)"
    PIP_DISABLE_PIP_VERSION_CHECK=1 "$venv/bin/python" -m pip install --quiet \
        --no-deps --no-build-isolation --no-index -e "$REPO"
    echo "$want" > "$stamp"
}

warm_numba_cache() {
    # Compile the micro engine's numba kernels into the on-disk cache once (a few seconds to
    # half a minute), so that the first run does not; quick (a check) when the cache is warm.
    local out stamp="$REPO/.venv/.fe2-numba-warm" want
    want="$(cat "$REPO"/fe2_dolfinx/micro/{kernels,ldl}.py | sha256sum | cut -d' ' -f1) ${NUMBA_CACHE_DIR:-default}"
    if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
        return 0
    fi
    if out="$("$REPO/.venv/bin/python" -m fe2_dolfinx.micro.backend --warm 2>&1)"; then
        log "micro engine: $(head -n 1 <<<"$out")"
        echo "$want" > "$stamp"
    else
        log "micro engine: could not warm the numba cache (the first run compiles):" >&2
        echo "$out" | tail -n 5 >&2
    fi
}

install_system
if [[ "$SYSTEM_ONLY" -eq 0 ]]; then
    install_venv
    warm_numba_cache
fi
