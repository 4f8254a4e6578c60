#!/usr/bin/env bash
# Build the container image with podman from a local Debian 12 base and use it as a user does.
#
#   scripts/check_container.sh [--no-cache] [--skip-tests]
#
# Steps (each timed; a summary is printed at the end and written to $W/summary.txt):
#   1. the podman tools (apt, if missing) and a private podman configuration under $W;
#   2. the base image debian:bookworm, made locally with mmdebstrap when podman lacks it
#      (no registry is needed);
#   3. podman build (--no-cache: rebuild every layer, to time a first build);
#   4. fe2 doctor in the image (as its non-root user), and under mpirun -n 2;
#   5. the main job (the demo) with a host folder mounted for the outputs: the README's command
#      as written, then as uid 1000 (--user 1000:1000) into a folder that uid owns;
#   6. the tests in the image as the non-root user (serial, then the mpi ones under mpirun -n 2),
#      against the installed package, not a source tree.
# Needs root on a Debian 12 host (podman rootful; crun -> runc and the ulimit line as in
# docs/setup.md). Not part of `make test` / .ci/run: a first build alone takes minutes.
# State: $FE2_CONTAINER_DIR (default /tmp/fe2-container). Image name: $FE2_IMAGE (fe2-dolfinx).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
W="${FE2_CONTAINER_DIR:-/tmp/fe2-container}"
IMAGE="${FE2_IMAGE:-fe2-dolfinx}"
BUILD_ARGS=()
RUN_TESTS=1
for arg in "$@"; do
    case "$arg" in
        --no-cache) BUILD_ARGS+=(--no-cache) ;;
        --skip-tests) RUN_TESTS=0 ;;
        -h|--help) sed -n '2,20p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "check_container: unknown argument: $arg" >&2; exit 2 ;;
    esac
done

mkdir -p "$W"
SUMMARY="$W/summary.txt"
: > "$SUMMARY"
T_ALL=$SECONDS
note() { echo "$*" | tee -a "$SUMMARY"; }
step() { echo; echo "== check_container: $*"; }
fail() { note "FAILED: $*"; exit 1; }
timed() {   # timed LABEL CMD...: run CMD, note its wall time
    local label="$1"; shift
    local t0=$SECONDS
    "$@" || fail "$label (exit $?)"
    note "$(printf '%-44s %4d s' "$label" $((SECONDS - t0)))"
}
[[ "$(id -u)" -eq 0 ]] || { echo "check_container: run as root (rootful podman)" >&2; exit 2; }

step "1. podman tools and configuration ($W)"
TOOLS=(podman buildah mmdebstrap uidmap runc slirp4netns fuse-overlayfs
       containernetworking-plugins iptables)
missing=()
for p in "${TOOLS[@]}"; do
    dpkg-query -W -f='${db:Status-Abbrev}' "$p" 2>/dev/null | grep -q '^ii' || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "installing: ${missing[*]}"
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
cat > "$W/storage.conf" <<EOF
[storage]
driver = "overlay"
graphroot = "$W/storage"
runroot = "$W/runroot"
EOF
cat > "$W/containers.conf" <<'EOF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
[engine]
runtime = "runc"
EOF
export CONTAINERS_STORAGE_CONF="$W/storage.conf" CONTAINERS_CONF="$W/containers.conf"
note "podman $(podman --version | awk '{print $3}'), runtime runc, storage $W/storage"

step "2. base image debian:bookworm"
BASE=docker.io/library/debian:bookworm
if podman image exists "$BASE"; then
    note "base image: present ($BASE)"
else
    make_base() {
        mmdebstrap --variant=minbase --mode=root --format=tar \
            --hook-dir=/usr/share/mmdebstrap/hooks/merged-usr bookworm "$W/bookworm.tar"
        podman import --change 'CMD ["bash"]' "$W/bookworm.tar" "$BASE"
    }
    timed "base image (mmdebstrap + import)" make_base
fi

step "3. podman build ${BUILD_ARGS[*]:-}"
COMMIT="$(git -C "$REPO" rev-parse HEAD 2>/dev/null || echo "")"
timed "podman build ${BUILD_ARGS[*]:-(layer cache)}" \
    podman build "${BUILD_ARGS[@]}" --build-arg FE2_GIT_COMMIT="$COMMIT" -t "$IMAGE" "$REPO"
SIZE="$(podman image inspect --format '{{.Size}}' "$IMAGE")"
note "$(awk -v s="$SIZE" -v i="$IMAGE" \
    'BEGIN { printf "image size %s: %.0f bytes (%.2f GB, %.2f GiB)", i, s, s / 1e9, s / 2^30 }')"

step "4. fe2 doctor in the image"
WHO="$(podman run --rm "$IMAGE" id)"
note "image user: $WHO"
grep -q '^uid=1000(fe2)' <<<"$WHO" || fail "the image does not run as the non-root user fe2 (uid 1000)"
timed "fe2 doctor" podman run --rm "$IMAGE" fe2 doctor
podman run --rm "$IMAGE" mpirun -n 2 fe2 doctor | grep -E '^(fe2-dolfinx|  MPI|status)' \
    | tee "$W/doctor_np2.txt"
grep -q 'MPI ranks       2' "$W/doctor_np2.txt" || fail "mpirun -n 2 fe2 doctor does not see 2 ranks"

step "5a. the README's volume command, as written, in an empty folder"
RD="$W/readme_run"
rm -rf "$RD" && mkdir -p "$RD"
README_CMD="$(grep -m1 -E '^mkdir -p out && docker run .*-v "\$PWD/out:/work/out" fe2-dolfinx' \
    "$REPO/README.md" | sed 's/ *#.*$//')"
[[ -n "$README_CMD" ]] || fail "README: no 'mkdir -p out && docker run ... -v \"\$PWD/out:/work/out\"' line"
echo "$README_CMD"
docker_as_podman() { (cd "$RD" && docker() { podman "$@"; } && eval "$README_CMD"); }
timed "demo, README command (podman as docker)" docker_as_podman
[[ -f "$RD/out/case2/run.json" && -f "$RD/out/case2/demo_summary.json" ]] \
    || fail "README command: no out/case2/run.json on the host"

step "5b. the demo as uid 1000 into a host folder it owns"
OD="$W/out_uid1000"
rm -rf "$OD" && mkdir -p "$OD" && chown 1000:1000 "$OD"
timed "demo, --user 1000:1000, mounted out/" \
    podman run --rm --user 1000:1000 -v "$OD:/work/out" "$IMAGE"
[[ -f "$OD/case2/run.json" ]] || fail "--user 1000: no case2/run.json on the host"
owner="$(stat -c '%u:%g' "$OD/case2/run.json")"
[[ "$owner" == "1000:1000" ]] || fail "--user 1000: run.json is owned by $owner, expected 1000:1000"
note "outputs on the host: $(find "$OD" -type f | wc -l) files, owned by $owner ($(du -sh "$OD" | cut -f1))"

if [[ "$RUN_TESTS" -eq 1 ]]; then
    step "6. the tests in the image (non-root, installed package)"
    T="/opt/fe2-dolfinx/tests"
    run_tests() {
        podman run --rm "$IMAGE" bash -c "set -e; cd /tmp
            python3 -c 'import fe2_dolfinx; print(\"testing\", fe2_dolfinx.__file__)'
            python3 -m pytest -q -p no:cacheprovider --color=no $T
            mpirun -n 2 python3 -m pytest -q -p no:cacheprovider --color=no $T/macro $T/demos \
                -m 'mpi and not slow'" 2>&1 | tee "$W/tests.log" | grep -E '^testing|passed|failed|error' 
        return "${PIPESTATUS[0]}"
    }
    timed "tests (serial + mpirun -n 2)" run_tests
fi

note "$(printf '%-44s %4d s' "check_container total" $((SECONDS - T_ALL)))"
note "check_container: passed"
