#!/usr/bin/env bash
# Is each preset's reference drivable in its action space? The NMPC (docs/nmpc.md) tracks the
# track's plan in a training preset's env (`driftlabd evaluate --nmpc --preset P`: the preset's
# throttle and steer bounds and its action smoothing, no feed-forward), on every shipped track x
# surface, one deterministic lap on the nominal plant; a markdown table of completion and lap
# time against the plan, beside the NMPC in its own env (throttle [0, 1], no smoothing).
#
#   scripts/drivability.sh [--tracks cheap|all] [--presets "mlt-tgrl mlt-tgrl-tuned"]
#                          [--surfaces "tarmac gravel snow"] [--jobs N]
#
# DRIFTLABD=path runs another driftlabd binary (default build/bin/driftlabd).
# --tracks cheap (default): the generated curriculum tracks and the karting and analytic files
# (plans of 1-16 s); all adds the circuits and GPS tracks (plans of 20-110 s each; the NMPC plans
# the track once per cell). docs/trainer.md, "Is the reference drivable?", has the table. Exits 1
# when a cell's evaluate failed (its row says so); a lap that does not complete is a row.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${DRIFTLABD:-$root/build/bin/driftlabd}"
which=cheap
jobs=2
presets="mlt-tgrl mlt-tgrl-tuned"
surfaces="tarmac gravel snow"
while [ $# -gt 0 ]; do
  case "$1" in
    --tracks) which="$2"; shift 2 ;;
    --presets) presets="$2"; shift 2 ;;
    --surfaces) surfaces="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    *) echo "usage: $0 [--tracks cheap|all] [--presets LIST] [--surfaces LIST] [--jobs N]" >&2; exit 2 ;;
  esac
done
case "$which" in cheap|all) ;; *) echo "--tracks: cheap or all" >&2; exit 2 ;; esac
[ -x "$bin" ] || { echo "$bin: not built (./driftlab build)" >&2; exit 1; }

cheap_tracks="straight hairpin hairpin-1 hairpin-2 hairpin-3 hairpin-4 hairpin-5 hairpin-chain
  senato lemans_alainprost_karting rounded_rectangle handling_track vendrell"
circuits="brandshatch nelson_ledges norisring oschersleben willow_springs_big_willow"
tracks="$cheap_tracks"
[ "$which" = all ] && tracks="$cheap_tracks $circuits"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# One cell (track, surface, env): $tmp/<index>.row.
cell() {
  local index="$1" track="$2" surface="$3" env="$4" ev
  local -a args=(evaluate --nmpc --track "$track" --surface "$surface" --laps 1 --json)
  [ "$env" = nmpc-env ] || args+=(--preset "$env")
  if ! ev="$("$bin" "${args[@]}" 2>/dev/null)"; then
    printf '| %s | %s | %s | ERROR: driftlabd evaluate failed | | | |\n' "$track" "$surface" "$env" \
      > "$tmp/$index.row"
    return 1
  fi
  /usr/bin/python3 - "$ev" "$track" "$surface" "$env" > "$tmp/$index.row" <<'EOF'
import json, sys
ev = json.loads(sys.argv[1])
ref = ev["reference_lap_time_s"]
done = ev["completed"] > 0
end = ",".join(ev["end_reasons"])
print("| %s | %s | %s | %s | %s | %s | %.0f |" % (
    sys.argv[2], sys.argv[3], sys.argv[4], "yes" if done else "NO (%s at %.0f m)" % (end, ev["lap_end_progress_m"][0]),
    "%.2f" % ev["lap_time_min_s"] if done else "-", "%.3f" % (ev["lap_time_min_s"] / ref) if done else "-",
    ev["sideslip_max_deg"]))
EOF
}

i=0
failed=0
for track in $tracks; do
  for surface in $surfaces; do
    for env in nmpc-env $presets; do
      i=$((i + 1))
      cell "$i" "$track" "$surface" "$env" &
      while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do wait -n || failed=1; done
    done
  done
done
while [ "$(jobs -rp | wc -l)" -gt 0 ]; do wait -n || failed=1; done
echo "| track | surface | env | lap done | lap s | x plan | max sideslip deg |"
echo "|---|---|---|---|---|---|---|"
for ((k = 1; k <= i; k++)); do cat "$tmp/$k.row"; done
exit "$failed"
