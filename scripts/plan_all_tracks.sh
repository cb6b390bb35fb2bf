#!/usr/bin/env bash
# Plans every shipped track with the default options (or extra driftlabd plan flags given as
# arguments) and prints a markdown table: lap time, solve time, iterations, sideslip, point-mass
# ratio. Used for docs/benchmarks.md. Run after ./driftlab build.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="$root/build/bin/driftlabd"
echo "| track | nodes | lap time s | point mass s (ratio) | converged | outer / inner it. | solve time s | max / mean sideslip deg | max speed m/s |"
echo "|---|---|---|---|---|---|---|---|---|"
for t in $("$bin" track list | awk '$2 == "file" {print $1}'); do
  json="$("$bin" plan --track "$t" --json "$@" || true)"
  /usr/bin/python3 -c '
import json, sys
d = json.loads(sys.argv[1])
print("| {track} | {nodes} | {lap_time_s:.2f} | {pm:.2f} ({ratio:.3f}) | {conv} | {outer_iterations} / {inner_iterations} | {solve_time_s:.1f} | {max_sideslip_deg:.1f} / {mean_abs_sideslip_deg:.1f} | {max_speed_mps:.1f} |".format(
    pm=d["point_mass_lap_time_s"], ratio=d["lap_time_s"] / d["point_mass_lap_time_s"],
    conv="yes" if d["converged"] else "NO", **d))' "$json"
done
