#!/usr/bin/env bash
# ./teleop compose-test: docker-compose.yml for real, in a Docker engine on this machine.
#
#   ci/compose_test.sh PYTHON     PYTHON: one with astro-teleop installed (./teleop passes its venv's)
#
# 1. An engine: the one DOCKER_HOST (or the default socket) reaches, else a private dockerd
#    (Debian's docker.io, installed if missing) with its own config: no bridge network, no
#    iptables, its socket and state under /run/astro-teleop-ci, its data-root in the cache.
# 2. Compose >= 2.24 and buildx: the client's own, else Debian trixie's docker-compose and
#    docker-buildx packages, downloaded with a separate apt state, unpacked (not installed) and
#    linked into $DOCKER_CONFIG/cli-plugins.
# 3. python:3.11-slim: the engine's, else (private engine) a stand-in made with debootstrap.
# 4. Build the image, `compose up` with docker-compose.host.yml on free loopback ports, check:
#    every service healthy with no restart, no bridge network, joint_state moves and comes from
#    exactly one bridge, the preview answers HTTP 200 (ci/compose_check.py, over Zenoh from here).
#    Then the same over mutual TLS with access control (docker-compose.secure.yml on top, with
#    certificates made by `astro-teleop certs --zenoh` and mounted read-only).
# 5. compose down, stop the dockerd it started, clean up: always, also on failure.
#
# Exit 0: every check passed, or skipped because no Docker engine can be started on this machine
# (said so); 1: a check or a step failed. The cache ($ASTRO_TELEOP_CI_CACHE, default
# /var/cache/astro-teleop-ci: the engine's images and build cache, the tools) makes the next
# run fast. Every container uses host networking; all traffic stays on 127.0.0.1.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${1:-$here/.venv/bin/python}"
cache="${ASTRO_TELEOP_CI_CACHE:-/var/cache/astro-teleop-ci}"
run="/run/astro-teleop-ci"  # the private engine's exec-root and socket (short: unix socket paths)
project="astro-teleop-ci"
services=(router gateway ik bridge preview)

t0=$(date +%s.%N)
failed=0
dockerd_pid=""
compose_started=0
rootfs=""
bad_services=()
keep_logs=0
logs="$(mktemp -d /tmp/astro-teleop-compose-test.XXXXXX)"

say() { printf '[compose-test] %s\n' "$*"; }
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
ok() { say "ok   $*"; }
fail() { say "FAIL $*"; failed=1; }
die() { say "FAIL $*"; failed=1; exit 1; }
skip() { say "SKIP: $*"; keep_logs=1; exit 0; }
step() { step_t=$(date +%s.%N); say "$*"; }
done_step() { say "  ... $* ($(elapsed "$step_t") s)"; }
# unmount_under, stop_pid, debian_mirror, apt_install, engine_reachable,
# start_private_engine, stop_private_engine, lock_ci_cache, ensure_engine
# shellcheck source=ci/docker_engine.sh
source "$here/ci/docker_engine.sh"

compose_extra=()  # the secure pass adds docker-compose.secure.yml
compose() {
  docker compose --ansi never -p "$project" \
    -f "$here/docker-compose.yml" -f "$here/docker-compose.host.yml" "${compose_extra[@]}" "$@"
}

cleanup() {
  local rc=$?
  set +e
  if ((compose_started)); then
    if ((rc != 0 || failed)); then
      compose logs --no-color --timestamps 2>&1 | sed 's/\x1b\[[0-9;]*[A-Za-z]//g' >"$logs/compose.log"
      say "container logs: $logs/compose.log"
      for svc in "${bad_services[@]}"; do
        compose logs --no-color --tail 8 "$svc" 2>&1 | sed -e 's/\x1b\[[0-9;]*[A-Za-z]//g' -e 's/^/    /'
      done
    fi
    compose down --timeout 10 --remove-orphans >>"$logs/down.log" 2>&1 || say "compose down failed"
  fi
  if [[ -n $dockerd_pid ]]; then
    docker image prune -f >/dev/null 2>&1  # earlier builds' untagged images (the cache stays)
  fi
  stop_private_engine
  if [[ -n $rootfs ]]; then
    unmount_under "$rootfs"
    rm -rf "$rootfs"
  fi
  ((rc == 0 && !failed && !keep_logs)) && rm -rf "$logs"
  say "total $(elapsed "$t0") s"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- 2. Compose v2 and buildx ----------------------------------------------------------------
compose_new_enough() {  # Compose >= 2.24 (ports: !reset) and a buildx
  local v
  v=$(docker compose version --short 2>/dev/null) || return 1
  v=${v#v}
  docker buildx version >/dev/null 2>&1 || return 1
  [[ $(printf '%s\n2.24.0\n' "$v" | sort -V | head -n 1) == 2.24.0 ]]
}

fetch_trixie_plugins() {
  local apt="$cache/apt" tools="$cache/tools" deb
  local opts=(-o "Dir::Etc::SourceList=$apt/sources.list" -o "Dir::Etc::SourceParts=$apt/sources.d"
    -o "Dir::State::Lists=$apt/lists" -o "Dir::Cache=$apt/cache" -o "APT::Sandbox::User=root")
  if ! compgen -G "$apt/debs/docker-compose_*.deb" >/dev/null ||
    ! compgen -G "$apt/debs/docker-buildx_*.deb" >/dev/null; then
    command -v apt-get >/dev/null || die "Compose v2 is missing and there is no apt-get to fetch it"
    mkdir -p "$apt/lists/partial" "$apt/cache/archives/partial" "$apt/sources.d" "$apt/debs"
    echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] $(debian_mirror) trixie main" \
      >"$apt/sources.list"
    say "  fetching docker-compose and docker-buildx from Debian trixie"
    {
      apt-get "${opts[@]}" update -qq &&
        (cd "$apt/debs" && apt-get "${opts[@]}" download docker-compose docker-buildx)
    } >"$logs/apt-trixie.log" 2>&1 || die "cannot fetch Compose v2 (see $logs/apt-trixie.log)"
  fi
  if [[ ! -x $tools/usr/libexec/docker/cli-plugins/docker-compose ]] ||
    [[ ! -x $tools/usr/libexec/docker/cli-plugins/docker-buildx ]]; then
    rm -rf "$tools"
    for deb in "$apt"/debs/*.deb; do dpkg -x "$deb" "$tools"; done
  fi
  export DOCKER_CONFIG="$cache/docker-config"
  mkdir -p "$DOCKER_CONFIG/cli-plugins"
  for plugin in docker-compose docker-buildx; do
    ln -sf "$tools/usr/libexec/docker/cli-plugins/$plugin" "$DOCKER_CONFIG/cli-plugins/$plugin"
  done
}

# --- 3. the base image -----------------------------------------------------------------------
make_base_image() {  # a stand-in for python:3.11-slim: Debian bookworm's Python 3.11 in a venv
  [[ $(id -u) -eq 0 ]] || die "python:3.11-slim is missing and making it needs root"
  command -v debootstrap >/dev/null || apt_install debootstrap ||
    die "debootstrap cannot be installed (see $logs/apt.log)"
  rootfs="$cache/rootfs.tmp"
  unmount_under "$rootfs"
  rm -rf "$rootfs"
  debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    bookworm "$rootfs" "$(debian_mirror)" >"$logs/debootstrap.log" 2>&1 ||
    die "debootstrap failed (see $logs/debootstrap.log)"
  # This machine's own CA certificates (e.g. a TLS-inspecting proxy's), for pip inside builds.
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    cp /usr/local/share/ca-certificates/*.crt "$rootfs/usr/local/share/ca-certificates/"
    chroot "$rootfs" update-ca-certificates >/dev/null
  fi
  chroot "$rootfs" python3 -m venv /opt/venv
  chroot "$rootfs" apt-get clean
  rm -rf "$rootfs"/var/lib/apt/lists/*
  tar -C "$rootfs" -c . | docker import \
    -c 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    -c 'ENV LANG=C.UTF-8' -c 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
    -c 'CMD ["python3"]' - python:3.11-slim >/dev/null
  rm -rf "$rootfs"
  rootfs=""
}

# --- run -------------------------------------------------------------------------------------
lock_ci_cache
ensure_engine

step "compose"
compose_new_enough || fetch_trixie_plugins
compose_new_enough || die "no Compose >= 2.24 with buildx: $(docker compose version 2>&1 | head -n 1)"
done_step "$(docker compose version | head -n 1), $(docker buildx version | head -n 1)"

step "base image"
if docker image inspect python:3.11-slim >/dev/null 2>&1; then
  done_step "python:3.11-slim present"
elif [[ -n $dockerd_pid ]]; then
  make_base_image
  done_step "python:3.11-slim made with debootstrap"
else
  done_step "python:3.11-slim missing: the build pulls it"
fi

read -r router_port preview_port < <("$python" -c '
import socket
socks = [socket.socket() for _ in range(2)]  # both open at once: two distinct free ports
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))')
export ASTRO_TELEOP_ROUTER_PORT="$router_port" ASTRO_TELEOP_PREVIEW_PORT="$preview_port"

step "build"
compose build >"$logs/build.log" 2>&1 || {
  tail -n 30 "$logs/build.log" | sed 's/^/    /'
  die "image build failed (see $logs/build.log)"
}
done_step "astro-teleop:latest, $(docker image inspect -f '{{.Size}}' astro-teleop:latest | awk '{ printf "%.0f MB", $1 / 1e6 }')"

step "up (router tcp/127.0.0.1:$router_port, preview http://127.0.0.1:$preview_port/)"
compose_started=1
compose up -d --no-build --wait --wait-timeout 180 >"$logs/up.log" 2>&1 ||
  fail "compose up --wait: $(grep -v '^ *$' "$logs/up.log" | tail -n 1)"
done_step "up"

check_containers() {  # every service running, healthy, never restarted
  local svc id state
  for svc in "${services[@]}"; do
    id=$(compose ps -q "$svc" 2>/dev/null)
    if [[ -z $id ]]; then
      fail "$svc: no container"
      continue
    fi
    state=$(docker inspect -f \
      '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}no-healthcheck{{end}} {{.RestartCount}}' "$id")
    if [[ $state == "running healthy 0" ]]; then
      ok "$svc $1: running, healthy, 0 restarts"
    else
      fail "$svc $1: status, health, restarts = $state"
      [[ " ${bad_services[*]} " == *" $svc "* ]] || bad_services+=("$svc")
    fi
  done
}
check_containers "after up"

if [[ -n $dockerd_pid ]]; then
  nets=$(docker network ls --format '{{.Name}}/{{.Driver}}' | tr '\n' ' ')
  if [[ $nets == *bridge* ]] || ip link show docker0 >/dev/null 2>&1; then
    fail "no bridge network: $nets"
  else
    ok "no bridge network (networks: $nets)"
  fi
fi

"$python" "$here/ci/compose_check.py" --router "tcp/127.0.0.1:$router_port" \
  --preview "http://127.0.0.1:$preview_port/" --timeout-s 30 || failed=1

check_containers "after the checks"
((failed)) && exit 1

# The same stack over mutual TLS with access control (docker-compose.secure.yml): certificates
# made here, readable by the image's user only, mounted read-only; the checks' session is a
# client with the recorder's certificate.
step "secure: down, certificates, up with docker-compose.secure.yml"
compose down --timeout 10 >>"$logs/down.log" 2>&1 || fail "compose down before the secure pass"
secure_certs="$logs/certs"
"$python" -m astro_teleop.services.cli certs --out "$secure_certs" --zenoh >"$logs/certs.log" 2>&1 ||
  die "astro-teleop certs --zenoh failed (see $logs/certs.log)"
if [[ $(id -u) -eq 0 ]]; then
  chown -R 10001:10001 "$secure_certs"  # the image's user; the files stay 0600
else
  export ASTRO_TELEOP_UID="$(id -u)" ASTRO_TELEOP_GID="$(id -g)"  # run the containers as us
fi
export ASTRO_TELEOP_CERTS="$secure_certs" ASTRO_TELEOP_ROUTER_HOST=127.0.0.1 \
  ASTRO_TELEOP_ROUTER_BIND=127.0.0.1 ASTRO_TELEOP_PREVIEW_BIND=127.0.0.1
compose_extra=(-f "$here/docker-compose.secure.yml")
compose up -d --no-build --wait --wait-timeout 180 >"$logs/up-secure.log" 2>&1 ||
  fail "secure compose up --wait: $(grep -v '^ *$' "$logs/up-secure.log" | tail -n 1)"
done_step "up (router tls/127.0.0.1:$router_port)"
check_containers "secure, after up"
"$python" "$here/ci/compose_check.py" --router "tls/127.0.0.1:$router_port" \
  --certs "$secure_certs" --preview "http://127.0.0.1:$preview_port/" --timeout-s 30 || failed=1
check_containers "secure, after the checks"

((failed)) && exit 1
say "all checks passed"
