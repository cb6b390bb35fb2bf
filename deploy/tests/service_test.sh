#!/usr/bin/env bash
# deploy_service_test: build/bin/driftlabd inside driftlabd.service's seccomp filters
# (SystemCallFilter= and MemoryDenyWriteExecute=, emulated by sandbox_exec.py with --strict, so
# that a filtered call or a W+X mapping kills the server) does the work a deployed server does —
# a plan, a training run with checkpoints, an evaluation from that checkpoint, a simulator
# session from Python — and the health check (deploy/healthcheck.py) tells SERVING, an unknown
# service and a stopped server apart. Loopback only. As root the server runs as nobody, as the
# unit runs it as driftlab.
# usage: service_test.sh BIN_DIR
set -euo pipefail

bin="$(cd "$1" && pwd)"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$(cd "$here/../.." && pwd)"
tmp="$(mktemp -d)"
chmod 0755 "$tmp"
srv_pid=""
cleanup() {
  if [ -n "$srv_pid" ]; then kill -KILL "$srv_pid" 2>/dev/null || true; fi
  rm -rf "$tmp"
}
trap cleanup EXIT
fail() {
  echo "deploy_service_test: FAIL: $*" >&2
  [ -f "$tmp/serve.err" ] && sed 's/^/  driftlabd: /' "$tmp/serve.err" >&2
  exit 1
}
note() { echo "deploy_service_test: $*"; }
# shellcheck source=serving.sh source-path=SCRIPTDIR
. "$here/serving.sh"
t0=$SECONDS
health=(/usr/bin/python3 "$here/../healthcheck.py")

state="$tmp/state"
sandbox_for "$here/../driftlabd.service" "$state"

start_server() {
  : >"$tmp/serve.err"
  "${sandbox[@]}" -- "$bin/driftlabd" serve --listen 127.0.0.1:0 --db "$state/driftlab.db" \
    --grace 5 "$@" 2>"$tmp/serve.err" &
  srv_pid=$!
  addr="$(serving_address "$tmp/serve.err" "$srv_pid")"
  [ -n "$addr" ] || fail "driftlabd did not start inside the filters"
}

stop_server() {
  kill -TERM "$srv_pid"
  local rc=0
  wait "$srv_pid" || rc=$?
  srv_pid=""
  [ "$rc" -eq 0 ] || fail "driftlabd exited $rc on SIGTERM (159 is SIGSYS: a filtered system call)"
}

start_server
note "driftlabd inside the unit's filters on $addr"

# The health check: the server, a service, an unknown service, a usage error.
"${health[@]}" --server "$addr" >/dev/null || fail "healthcheck: server not SERVING"
"${health[@]}" --server "$addr" --service driftlab.v1.JobService >/dev/null \
  || fail "healthcheck: driftlab.v1.JobService not SERVING"
rc=0; "${health[@]}" --server "$addr" --service no.such.Service 2>/dev/null || rc=$?
[ "$rc" -eq 1 ] || fail "healthcheck of an unknown service exited $rc, not 1"
rc=0; "${health[@]}" --no-such-flag 2>/dev/null || rc=$?
[ "$rc" -eq 2 ] || fail "healthcheck with a bad flag exited $rc, not 2"

# A deployed server's work, through driftctl.
ctl=("$bin/driftctl" --server "$addr")
"${ctl[@]}" plan --track senato >"$tmp/plan.out" 2>&1 || { cat "$tmp/plan.out" >&2; fail "plan job failed"; }
"${ctl[@]}" train --preset mlt-tgrl --track senato --episodes 2 --checkpoint-every 1 >"$tmp/train.out" 2>&1 \
  || { cat "$tmp/train.out" >&2; fail "train job failed"; }
run="$(grep -o 'runs/[0-9]*' "$tmp/train.out" | tail -1)"
[ -n "$run" ] || { cat "$tmp/train.out" >&2; fail "train job named no run"; }
[ -n "$(find "$state" -path '*/runs/*' -type f | head -1)" ] || fail "no checkpoint under the state directory"
"${ctl[@]}" evaluate --run "$run" --track senato --laps 1 >"$tmp/eval.out" 2>&1 \
  || { cat "$tmp/eval.out" >&2; fail "evaluate job from $run's checkpoint failed"; }
note "plan, train (checkpoints) and evaluate done ($((SECONDS - t0)) s)"

# A simulator session from the Python client.
if [ -f "$bin/../python/driftlab_pb2.py" ]; then
  env DRIFTLAB_PY_STUBS="$bin/../python" PYTHONPATH="$src/client/python" PYTHONDONTWRITEBYTECODE=1 \
    /usr/bin/python3 - "$addr" <<'EOF' || fail "a session from the Python client failed"
import sys
import numpy as np
from driftlab import Client, RemoteEnv
env = RemoteEnv(Client(sys.argv[1]), track="senato")
env.reset()
for _ in range(20):
    _, _, terminated, truncated, _ = env.step((env.action_space.low + env.action_space.high) / 2)
    if terminated or truncated:
        env.reset()
env.close()
EOF
  note "Python session stepped"
fi

stop_server
rc=0; "${health[@]}" --server "$addr" --timeout 2 2>/dev/null || rc=$?
[ "$rc" -eq 1 ] || fail "healthcheck of a stopped server exited $rc, not 1"

# A restart on the same state directory (the unit's Restart=on-failure, an upgrade).
start_server
"${health[@]}" --server "$addr" >/dev/null || fail "healthcheck after a restart failed"
"$bin/driftctl" --server "$addr" runs show "$run" >/dev/null || fail "$run is gone after a restart"
stop_server

# TLS, mutual TLS and tokens, as a networked deployment runs (still on loopback): the health
# check speaks TLS with the CA (and a client certificate where the server wants one) and needs
# no token; a plaintext check fails.
certs="$tmp/certs"
bash "$src/tests/tls/make_test_certs.sh" "$certs" || fail "tests/tls/make_test_certs.sh failed"
printf 'ops %s admin\n' "$(od -An -N32 -tx1 /dev/urandom | tr -d ' \n')" >"$certs/tokens"
chmod 0640 "$certs/tokens"
# The server reads them as the user it runs as (nobody, when the test runs as root).
[ "$(id -u)" -ne 0 ] || chown -R nobody "$certs"
extra=(--tls-cert "$certs/server.crt" --tls-key "$certs/server.key" --auth-tokens "$certs/tokens")
start_server "${extra[@]}"
"${health[@]}" --server "$addr" --ca "$certs/ca.crt" >/dev/null || fail "healthcheck over TLS failed"
DRIFTLAB_CA="$certs/ca.crt" DRIFTLAB_TLS_SERVER_NAME=localhost "${health[@]}" --server "$addr" >/dev/null \
  || fail "healthcheck over TLS from DRIFTLAB_CA and DRIFTLAB_TLS_SERVER_NAME failed"
rc=0; "${health[@]}" --server "$addr" --timeout 2 2>/dev/null || rc=$?
[ "$rc" -eq 1 ] || fail "a plaintext healthcheck of a TLS server exited $rc, not 1"
stop_server
start_server "${extra[@]}" --tls-client-ca "$certs/ca.crt"
"${health[@]}" --server "$addr" --ca "$certs/ca.crt" --cert "$certs/client.crt" --key "$certs/client.key" \
  >/dev/null || fail "healthcheck over mutual TLS failed"
rc=0; "${health[@]}" --server "$addr" --ca "$certs/ca.crt" --timeout 2 2>/dev/null || rc=$?
[ "$rc" -eq 1 ] || fail "a healthcheck without a client certificate exited $rc against mutual TLS, not 1"
stop_server
note "health check over TLS and mutual TLS"

note "passed in $((SECONDS - t0)) s"
