#!/usr/bin/env bash
# The classical controller's floor on every shipped track x surface (issue 16), as a markdown
# table: the speed scale `driftlabd evaluate --classical` chooses (its search: docs/trainer.md),
# its trial laps, whether the lap completed, the lap time, and its ratio to the reference it
# drives (the centreline with the conservative profile) and to the minimum-lap-time plan
# (`driftlabd plan`, default options: the plan the lap-time tables of docs/benchmarks.md use).
#
#   scripts/classical_floor.sh [--plans cheap|all|none] [--jobs N] [--surfaces "tarmac gravel snow"]
#
# --plans: which tracks get a plan for the last column (default cheap: the generated curriculum
# tracks and the karting and analytic files, 1-16 s a solve; all adds the circuits and GPS
# tracks, 20-110 s each). --jobs: cells at a time (default 2). Run after ./driftlab build. On two
# cores: about 3 minutes with the default plans (39 solves), 20 s with --plans none. Exits 1
# when a cell's evaluate failed (its row says so); a lap that does not complete is a row, not a
# failure.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="$root/build/bin/driftlabd"
plans=cheap
jobs=2
surfaces="tarmac gravel snow"
while [ $# -gt 0 ]; do
  case "$1" in
    --plans) plans="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    --surfaces) surfaces="$2"; shift 2 ;;
    *) echo "usage: $0 [--plans cheap|all|none] [--jobs N] [--surfaces LIST]" >&2; exit 2 ;;
  esac
done
case "$plans" in cheap|all|none) ;; *) echo "--plans: cheap, all or none" >&2; exit 2 ;; esac
[ -x "$bin" ] || { echo "$bin: not built (./driftlab build)" >&2; exit 1; }

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# One cell: writes $tmp/<index>.row (tab-separated) from the evaluate and plan JSON.
cell() {
  local index="$1" track="$2" surface="$3" plan="$4"
  local ev pl=""
  if ! ev="$("$bin" evaluate --classical --track "$track" --surface "$surface" --laps 1 --json)"; then
    printf '%s\t%s\tERROR: driftlabd evaluate failed\n' "$track" "$surface" > "$tmp/$index.row"
    return 1
  fi
  if [ "$plan" = yes ]; then
    pl="$("$bin" plan --track "$track" --surface "$surface" --json --quiet || true)"
  fi
  /usr/bin/python3 - "$ev" "$pl" "$track" "$surface" > "$tmp/$index.row" <<'EOF'
import json, sys
ev = json.loads(sys.argv[1])
pl = json.loads(sys.argv[2]) if sys.argv[2].strip() else None
lap = ev["lap_time_min_s"] if ev["completed"] else None
ref = ev["reference_lap_time_s"]
end = ",".join(ev["end_reasons"])
row = [sys.argv[3], sys.argv[4], "%.2f" % ev["classical_speed_scale"], str(ev["classical_trial_laps"]),
       "yes" if ev["completed"] else "NO (%s)" % end,
       "%.2f" % lap if lap else "-", "%.2f" % (lap / ref) if lap else "-"]
if pl and lap:
    mark = "" if pl.get("converged") else " (plan not converged)"
    row += ["%.2f" % pl["lap_time_s"], "%.2f%s" % (lap / pl["lap_time_s"], mark)]
else:
    row += ["-", "-"]
print("\t".join(row))
EOF
}
export -f cell
export bin tmp

# The cells in `driftlabd track list` order, surface by surface.
index=0
: > "$tmp/cells"
for surface in $surfaces; do
  while read -r name kind source; do
    plan=no
    case "$plans" in
      all) plan=yes ;;
      cheap) if [ "$kind" = generated ] || [[ "$source" == */karting/* || "$source" == */analytic/* ]]; then plan=yes; fi ;;
    esac
    printf '%05d %s %s %s\n' "$index" "$name" "$surface" "$plan" >> "$tmp/cells"
    index=$((index + 1))
  done < <("$bin" track list | awk '{print $1, $2, $3}')
done
status=0
xargs -P "$jobs" -L 1 bash -c 'cell "$@"' _ < "$tmp/cells" || status=1

echo "| track | surface | speed scale | trial laps | completed | lap s | x reference | plan s | x plan |"
echo "|---|---|---|---|---|---|---|---|---|"
for f in "$tmp"/*.row; do
  sed 's/\t/ | /g; s/^/| /; s/$/ |/' "$f"
done
exit "$status"
