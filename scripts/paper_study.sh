#!/usr/bin/env bash
# The paper's results table and ablation (docs/results.md) on this machine: starts driftlabd on
# DATA-DIR unless one already serves PORT, creates the study of SPEC (docs/results/study.json;
# its request id makes a repeated create return the same study), and writes the study's report
# (table.md, table.csv, ablation.csv, cells.csv, figures/) into OUT every --every seconds until
# the study ends or --for seconds have passed. Stop it at any time: the server keeps the study.
# A server stopped mid-study (SIGTERM, or the end of a session) interrupts the running jobs;
# started again on the same DATA-DIR (this script does that) it continues the unfinished cells
# from their checkpoints, and finished cells are never run again.
#
# usage: scripts/paper_study.sh [--data-dir DIR] [--port P] [--bin DIR] [--spec FILE]
#                               [--out DIR] [--every S] [--for S] [--stop] [--report-only]
#   --data-dir   the server's store and checkpoints (default /var/tmp/driftlab-paper-study)
#   --port       its loopback port (default 50900)
#   --bin        where driftlabd and driftctl are (default build/bin)
#   --for        stop watching after this many seconds (default: until the study ends)
#   --stop       then stop the server too (SIGTERM: the running jobs checkpoint)
#   --report-only  write the report once and exit
set -euo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
data_dir=/var/tmp/driftlab-paper-study
port=50900
bin="$here/build/bin"
spec="$here/docs/results/study.json"
out="$here/docs/results"
every=600
duration=0
stop=0
report_only=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --data-dir) data_dir="$2"; shift 2 ;;
    --port) port="$2"; shift 2 ;;
    --bin) bin="$2"; shift 2 ;;
    --spec) spec="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --every) every="$2"; shift 2 ;;
    --for) duration="$2"; shift 2 ;;
    --stop) stop=1; shift ;;
    --report-only) report_only=1; shift ;;
    -h|--help) sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "paper_study.sh: unknown argument $1 (--help)" >&2; exit 2 ;;
  esac
done

server="127.0.0.1:$port"
ctl() { "$bin/driftctl" --server "$server" "$@"; }

if ! ctl info >/dev/null 2>&1; then
  mkdir -p "$data_dir"
  echo "starting driftlabd on $server (data in $data_dir, log $data_dir/server.log)" >&2
  nohup "$bin/driftlabd" serve --data-dir "$data_dir" --db "$data_dir/driftlab.db" \
    --listen "$server" --workers 2 \
    >>"$data_dir/server.log" 2>&1 &
  for _ in $(seq 1 100); do
    ctl info >/dev/null 2>&1 && break
    sleep 0.2
  done
  ctl info >/dev/null
fi

study="$(ctl study run "$spec" --name "paper reproduction" --experiment paper \
  --request-id paper-reproduction --detach)"
echo "$study" >&2

report() {
  ctl study report "$study" --out "$out" >/dev/null
  ctl study show "$study" | head -1 >&2
}

if [[ $report_only -eq 1 ]]; then
  report
  exit 0
fi
start=$SECONDS
while true; do
  # A failed call (a busy or restarting server) is tried again next period: the study goes on
  # in the server whether or not this script watches it.
  if ! state="$(ctl --json study show "$study" | /usr/bin/python3 -c \
    'import json, sys; print(json.load(sys.stdin)["state"])')"; then
    echo "paper_study.sh: could not read $study; trying again in ${every} s" >&2
    state=STUDY_STATE_RUNNING
  else
    report || echo "paper_study.sh: the report failed; trying again in ${every} s" >&2
  fi
  [[ "$state" != "STUDY_STATE_RUNNING" ]] && break
  if [[ $duration -gt 0 && $((SECONDS - start)) -ge $duration ]]; then break; fi
  sleep "$every"
done
if [[ $stop -eq 1 ]]; then
  pkill -TERM -f -- "driftlabd serve --data-dir $data_dir --db $data_dir/driftlab.db" || true
fi
