# Shared by ci/compose_test.sh and ci/openxr_test.sh (sourced): a Docker engine on this machine.
#
# The caller defines say, skip, die, step and done_step, and the variables logs (its log folder), cache (the CI
# cache: the private engine's data-root), run (the private engine's socket and exec-root) and
# dockerd_pid (empty; set when a private engine is started). stop_private_engine undoes
# start_private_engine: call it from the caller's EXIT trap.
# shellcheck shell=bash

unmount_under() {  # every mount point below $1, deepest first (leftover nsfs, overlay, proc)
  awk -v p="$1/" 'index($2, p) == 1 { print $2 }' /proc/mounts | sort -r | while read -r m; do
    umount -l "$m" 2>/dev/null || true
  done
}

stop_pid() {  # $1 pid, $2 seconds before SIGKILL
  local pid="$1" i
  kill -TERM "$pid" 2>/dev/null || return 0
  for ((i = 0; i < $2 * 10; i++)); do
    kill -0 "$pid" 2>/dev/null || return 0
    sleep 0.1
  done
  kill -KILL "$pid" 2>/dev/null || true
}

debian_mirror() {  # the Debian mirror this machine's apt uses
  local uri
  uri=$(grep -hs -v '^[[:space:]]*#' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list |
    grep -E '^(URIs:|deb )' | grep -o -E 'https?://[^ ]+' | grep -v security |
    grep -E '/debian/?$' | head -n 1) || true
  echo "${uri:-http://deb.debian.org/debian}"
}

apt_install() {  # packages...; keeps services from starting on install (policy-rc.d)
  local policy=/usr/sbin/policy-rc.d made=0
  if [[ ! -e $policy ]]; then
    printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod +x "$policy" && made=1
  fi
  say "  apt-get install $*"
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      --no-install-recommends "$@"; } >"$logs/apt.log" 2>&1
  local rc=$?
  ((made)) && rm -f "$policy"
  return $rc
}

engine_reachable() { command -v docker >/dev/null && docker info >/dev/null 2>&1; }

start_private_engine() {
  [[ $(id -u) -eq 0 ]] || skip "no Docker engine is reachable and starting one needs root"
  if ! command -v dockerd >/dev/null; then
    command -v apt-get >/dev/null || skip "no Docker engine and no apt-get to install docker.io"
    apt_install docker.io || skip "docker.io cannot be installed here (see $logs/apt.log)"
  fi
  mkdir -p "$run" "$cache/docker"
  # A dockerd left by a run of this script that was killed: its pid file is in our own folder.
  local stale
  stale=$(cat "$run/dockerd.pid" 2>/dev/null || true)
  if [[ -n $stale && $(cat "/proc/$stale/comm" 2>/dev/null) == dockerd ]]; then
    say "  stopping the dockerd a killed run left ($stale)"
    stop_pid "$stale" 30
  fi
  unmount_under "$run"
  cat >"$run/daemon.json" <<EOF
{
  "bridge": "none", "iptables": false, "ip-forward": false, "ip-masq": false,
  "data-root": "$cache/docker", "exec-root": "$run/exec", "pidfile": "$run/dockerd.pid",
  "hosts": ["unix://$run/docker.sock"]
}
EOF
  dockerd --config-file "$run/daemon.json" >"$logs/dockerd.log" 2>&1 9>&- &  # not our lock
  dockerd_pid=$!
  export DOCKER_HOST="unix://$run/docker.sock"
  local i
  for ((i = 0; i < 300; i++)); do
    kill -0 "$dockerd_pid" 2>/dev/null || {
      dockerd_pid=""
      skip "dockerd does not start on this machine: $(tail -n 1 "$logs/dockerd.log")"
    }
    docker info >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  skip "dockerd did not answer within 30 s: $(tail -n 1 "$logs/dockerd.log")"
}

stop_private_engine() {  # the dockerd start_private_engine started, and what it mounted
  [[ -n $dockerd_pid ]] || return 0
  stop_pid "$dockerd_pid" 30
  wait "$dockerd_pid" 2>/dev/null
  [[ -f $run/exec/containerd/containerd.pid ]] && stop_pid "$(cat "$run/exec/containerd/containerd.pid")" 10
  unmount_under "$run"
  unmount_under "$cache/docker"
  rm -rf "$run"
  dockerd_pid=""
}

lock_ci_cache() {  # one container test at a time: they share the engine and its data-root
  mkdir -p "$cache"
  exec 9>"$cache/lock"
  flock -w 900 9 || die "another CI step (compose-test, openxr-test) holds $cache/lock"
}

ensure_engine() {  # the engine DOCKER_HOST (or the default socket) reaches, else a private one
  step "engine"
  if engine_reachable; then
    done_step "using the engine at ${DOCKER_HOST:-the default socket}: $(docker version -f '{{.Server.Version}}')"
  else
    start_private_engine
    done_step "private dockerd $(docker version -f '{{.Server.Version}}') (pid $dockerd_pid), data in $cache/docker"
  fi
}
