# shellcheck shell=bash
# Sourced by the deploy tests: how they start driftlabd as driftlabd.service would.

# sandbox_for UNIT STATE_DIR: sets the array `sandbox` to the command prefix that runs a program
# inside UNIT's seccomp filters (sandbox_exec.py --strict: a denied call kills it) and makes
# STATE_DIR (created) the server's: as root, the program runs as nobody, as the unit runs it as
# driftlab, and STATE_DIR becomes nobody's.
sandbox_for() {
  local unit="$1" state="$2"
  mkdir -p "$state"
  sandbox=(/usr/bin/python3 "$(dirname "${BASH_SOURCE[0]}")/sandbox_exec.py" --unit "$unit" --strict)
  if [ "$(id -u)" -eq 0 ]; then
    chown nobody "$state"
    sandbox+=(--user nobody)
  fi
}

# serving_address ERR_FILE PID: waits up to 30 s for driftlabd's "driftlabd: serving on
# HOST:PORT" line in ERR_FILE (its stderr) and prints HOST:PORT; prints nothing when the process
# PID ends first or the time runs out.
serving_address() {
  local err="$1" pid="$2"
  for _ in $(seq 300); do
    grep -q "serving on" "$err" && break
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  sed -n 's/.*serving on \([^ ]*\).*/\1/p' "$err"
}
