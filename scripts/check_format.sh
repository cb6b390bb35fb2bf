#!/usr/bin/env bash
# Checks that the project's own C++ sources follow the root .clang-format (Google base, 100
# columns). Prints the files that differ and exits 1 when there are any. Used by the
# format_check test (./driftlab test); fix with: scripts/check_format.sh --fix
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
command -v clang-format >/dev/null 2>&1 || { echo "clang-format not found (Debian: clang-format)" >&2; exit 1; }
if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
  mapfile -t files < <(git ls-files --cached --others --exclude-standard -- '*.cc' '*.h' | grep -v '^client/dashboard/node_modules/')
else
  mapfile -t files < <(find base sim planner trainer server client tests -name '*.cc' -o -name '*.h')
fi
if [ "${1:-}" = "--fix" ]; then
  for f in "${files[@]}"; do [ -f "$f" ] && clang-format -i "$f"; done
  exit 0
fi
bad=0
for f in "${files[@]}"; do
  [ -f "$f" ] || continue
  if ! clang-format --dry-run --Werror "$f" >/dev/null 2>&1; then
    echo "not formatted: $f (scripts/check_format.sh --fix)"
    bad=1
  fi
done
exit "$bad"
