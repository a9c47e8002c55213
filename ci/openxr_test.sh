#!/usr/bin/env bash
# ./teleop openxr-test: the gateway's OpenXR source against a real OpenXR runtime, Monado 25
# (Debian trixie), headless, in a Docker container; the simulated robot driven through it.
#
#   ci/openxr_test.sh
#
# Monado 25 needs libc6 >= 2.38: it cannot run on bookworm, so it runs in a trixie image.
# 1. An engine: the one DOCKER_HOST (or the default socket) reaches, else a private dockerd
#    (Debian's docker.io, installed if missing; no bridge network, no iptables), as
#    ci/docker_engine.sh starts it for both scripts (socket folder /run/astro-teleop-ci).
# 2. The image astro-teleop-openxr:<key>, reused when present. Else made here: debootstrap
#    trixie with ci/openxr/packages.txt, a venv at /opt/venv with the project's dependencies
#    and its openxr extra (pyopenxr), `docker import`. <key> hashes packages.txt, pyproject.toml
#    and this recipe, so a change of any makes a new image.
# 3. `docker run --network host` with the working tree mounted read-only at /src and the log
#    folder at /out: ci/openxr/in_container.sh installs the project (no deps) and runs
#    ci/openxr/openxr_check.py (Monado's remote driver + null compositor, the source, router,
#    IK, bridge, gateway; a stop and restart of monado-service). The recording of the runtime's
#    snapshots lands in the log folder (monado_recording.json).
# 4. Stops what it started (container, dockerd), always, also on failure.
#
# Exit 0: every check passed, or skipped because no Docker engine can be started here (said
# so); 1: a check or a step failed. Runs hold $cache/lock (as compose-test does), one at a time.
# Every container uses host networking; the checks use 127.0.0.1 (and Monado's fixed remote
# driver port 4242, which must be free on the host).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache="${ASTRO_TELEOP_CI_CACHE:-/var/cache/astro-teleop-ci}"
run="/run/astro-teleop-ci"  # the private engine's exec-root and socket (as compose_test.sh)
recipe_version=1            # bump when the image recipe below changes meaning

t0=$(date +%s.%N)
failed=0
dockerd_pid=""
container=""
rootfs=""
keep_logs=0
logs="$(mktemp -d /tmp/astro-teleop-openxr-test.XXXXXX)"

say() { printf '[openxr-test] %s\n' "$*"; }
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
die() { say "FAIL $*"; failed=1; exit 1; }
skip() { say "SKIP: $*"; keep_logs=1; exit 0; }
step() { step_t=$(date +%s.%N); say "$*"; }
done_step() { say "  ... $* ($(elapsed "$step_t") s)"; }
# unmount_under, stop_pid, debian_mirror, apt_install, engine_reachable,
# start_private_engine, stop_private_engine, lock_ci_cache, ensure_engine
# shellcheck source=ci/docker_engine.sh
source "$here/ci/docker_engine.sh"

cleanup() {
  local rc=$?
  set +e
  if [[ -n $container ]]; then
    docker rm -f "$container" >/dev/null 2>&1
  fi
  stop_private_engine
  if [[ -n $rootfs ]]; then
    unmount_under "$rootfs"
    rm -rf "$rootfs"
  fi
  if ((rc != 0 || failed || keep_logs)); then
    say "logs: $logs"
  else
    rm -rf "$logs"
  fi
  say "total $(elapsed "$t0") s"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- 2. the image ----------------------------------------------------------------------------
packages() { grep -v -E '^[[:space:]]*(#|$)' "$here/ci/openxr/packages.txt" | paste -sd, -; }

image_key() {
  { echo "recipe $recipe_version"; packages
    python3 -c 'import sys, tomllib; p = tomllib.load(open(sys.argv[1], "rb"))["project"]
print(*p["dependencies"], *p["optional-dependencies"]["openxr"], sep="\n")' "$here/pyproject.toml"
  } | sha256sum | cut -c1-12
}

make_image() {  # $1: image name
  [[ $(id -u) -eq 0 ]] || die "the image is missing and making it needs root (debootstrap)"
  command -v debootstrap >/dev/null || apt_install debootstrap ||
    die "debootstrap cannot be installed (see $logs/apt.log)"
  rootfs="$cache/openxr-rootfs.tmp"
  unmount_under "$rootfs"
  rm -rf "$rootfs"
  local t
  t=$(date +%s.%N)
  debootstrap --variant=minbase --include="$(packages)" trixie "$rootfs" "$(debian_mirror)" \
    >"$logs/debootstrap.log" 2>&1 || die "debootstrap trixie failed (see $logs/debootstrap.log)"
  say "  debootstrap trixie + $(packages | tr ',' '\n' | wc -l) packages ($(elapsed "$t") s)"
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    cp /usr/local/share/ca-certificates/*.crt "$rootfs/usr/local/share/ca-certificates/"
    chroot "$rootfs" update-ca-certificates >/dev/null 2>&1
  fi
  t=$(date +%s.%N)
  python3 -c 'import sys, tomllib; p = tomllib.load(open(sys.argv[1], "rb"))["project"]
print(*p["dependencies"], *p["optional-dependencies"]["openxr"], sep="\n")' \
    "$here/pyproject.toml" >"$rootfs/tmp/requirements.txt"
  # /proc for pip inside the chroot; the host's pip settings (PIP_*) stay out.
  mount -t proc proc "$rootfs/proc"
  env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt chroot "$rootfs" sh -c '
      python3 -m venv /opt/venv &&
      /opt/venv/bin/pip install -q --no-cache-dir --disable-pip-version-check \
        -r /tmp/requirements.txt "setuptools>=69" wheel' >"$logs/pip.log" 2>&1 ||
    die "pip install in the image failed (see $logs/pip.log)"
  umount "$rootfs/proc"
  say "  venv /opt/venv: the project's dependencies + pyopenxr ($(elapsed "$t") s)"
  chroot "$rootfs" apt-get clean
  rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs/tmp/requirements.txt"
  t=$(date +%s.%N)
  tar -C "$rootfs" -c . | docker import \
    -c 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    -c 'ENV LANG=C.UTF-8 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1' \
    -c 'ENV XR_RUNTIME_JSON=/usr/share/openxr/1/openxr_monado.json' \
    -c 'CMD ["bash"]' - "$1" >/dev/null || die "docker import failed"
  say "  docker import ($(elapsed "$t") s)"
  rm -rf "$rootfs"
  rootfs=""
}

# --- run -------------------------------------------------------------------------------------
lock_ci_cache
ensure_engine

image="astro-teleop-openxr:$(image_key)"
step "image $image"
if docker image inspect "$image" >/dev/null 2>&1; then
  done_step "present: reused"
else
  make_image "$image"
  # Older keys' images: the recipe or the dependencies changed since.
  docker images --format '{{.Repository}}:{{.Tag}}' astro-teleop-openxr |
    grep -v -x -F "$image" | xargs -r docker rmi >/dev/null 2>&1 || true
  done_step "made: $(docker image inspect -f '{{.Size}}' "$image" | awk '{ printf "%.0f MB", $1 / 1e6 }')"
fi

step "test (monado-service, the OpenXR source, router, IK, bridge, gateway; --network host)"
out="$logs/out"
mkdir -p "$out"
container="astro-teleop-openxr-test-$$"
rc=0
docker run --name "$container" --network host --init \
  -v "$here:/src:ro" -v "$out:/out" "$image" bash /src/ci/openxr/in_container.sh || rc=$?
done_step "test run, exit $rc"
[[ -f $out/monado_recording.json ]] && say "recording of the runtime: $out/monado_recording.json" && keep_logs=1
((rc == 0)) || die "checks failed (logs in $out)"
say "all checks passed"
