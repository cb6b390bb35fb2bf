#!/usr/bin/env bash
# deploy_package_test: builds the Debian package with CPack from the built tree (into a temporary
# folder, not build/) and checks it as a Debian package:
#   - control: name, version, architecture; Depends covers the package of every shared library
#     driftlabd and driftctl link (each soname found through ldconfig and dpkg -S);
#   - maintainer scripts: present, executable, sh -n (and shellcheck where installed); conffiles
#     are exactly the files under /etc;
#   - contents: the files every part needs, owned by root, nothing that must not be there
#     (node_modules, byte code, /usr/local);
#   - the extracted tree: driftlabd and driftctl run (--help, version), no library missing, the
#     Python package imports its installed stubs, the health check runs;
#   - the units: systemd-analyze verify without a single warning (ExecStart pointed at the
#     extracted binary), systemd-analyze security at most 2.0, TimeoutStopSec above --grace;
#   - the packaged server started the way the unit starts it (its ExecStart with the default
#     conffile's DRIFTLABD_ARGS, port 0 instead of 50051) under the unit's seccomp filters
#     (sandbox_exec.py), answers the packaged health check and exits 0 on SIGTERM.
# usage: package_test.sh BUILD_DIR DEB_FILE_NAME
set -euo pipefail

build="$(cd "$1" && pwd)"
deb_name="$2"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
tmp="$(mktemp -d)"
chmod 0755 "$tmp"  # the server below may run as nobody
srv_pid=""
cleanup() {
  if [ -n "$srv_pid" ]; then kill -KILL "$srv_pid" 2>/dev/null || true; fi
  rm -rf "$tmp"
}
trap cleanup EXIT
fail() { echo "deploy_package_test: FAIL: $*" >&2; exit 1; }
note() { echo "deploy_package_test: $*"; }
# shellcheck source=serving.sh source-path=SCRIPTDIR
. "$here/serving.sh"
t0=$SECONDS

for tool in cpack dpkg-deb dpkg-shlibdeps systemd-analyze objdump; do
  command -v "$tool" >/dev/null 2>&1 || fail "$tool not found (deploy/debian-packages.txt lists its package)"
done

# 1. The package.
cpack --config "$build/CPackConfig.cmake" -B "$tmp/out" >"$tmp/cpack.log" 2>&1 \
  || { cat "$tmp/cpack.log" >&2; fail "cpack failed"; }
deb="$tmp/out/$deb_name"
[ -f "$deb" ] || { cat "$tmp/cpack.log" >&2; fail "cpack did not write $deb_name"; }
note "$deb_name: $(du -k "$deb" | cut -f1) KiB, installed $(dpkg-deb -f "$deb" Installed-Size) KiB ($((SECONDS - t0)) s)"

# 2. Control fields.
version="${deb_name#driftlab_}"; version="${version%_amd64.deb}"
[ "$(dpkg-deb -f "$deb" Package)" = driftlab ] || fail "Package is not driftlab"
[ "$(dpkg-deb -f "$deb" Version)" = "$version" ] || fail "Version is not $version"
[ "$(dpkg-deb -f "$deb" Architecture)" = amd64 ] || fail "Architecture is not amd64"
[ -n "$(dpkg-deb -f "$deb" Maintainer)" ] || fail "no Maintainer"
depends="$(dpkg-deb -f "$deb" Depends)"
[ -n "$depends" ] || fail "no Depends"
# Depends as a list of names (alternatives split, version constraints dropped).
dep_names=" $(echo "$depends" | tr ',|' '\n' | sed 's/(.*)//; s/[[:space:]]//g' | sort -u | tr '\n' ' ') "
[[ "$dep_names" == *" adduser "* ]] || fail "Depends lacks adduser (postinst): $depends"

# 3. Extract the data and the control files.
root="$tmp/root"
dpkg-deb -x "$deb" "$root"
dpkg-deb -e "$deb" "$tmp/control"

# Every shared library the binaries link comes from a package that Depends names. (Outputs are
# captured before they are searched: with pipefail, grep -q closing a pipe early fails it.)
ldconfig -p >"$tmp/ldcache"
declare -A lib_path=()
for bin in usr/bin/driftlabd usr/bin/driftctl; do
  [ -x "$root/$bin" ] || fail "/$bin missing or not executable"
  libs="$(ldd "$root/$bin")"
  if grep -q "not found" <<<"$libs"; then
    grep "not found" <<<"$libs" >&2
    fail "/$bin: libraries not found"
  fi
  for soname in $(objdump -p "$root/$bin" | awk '$1 == "NEEDED" {print $2}'); do
    path="$(awk -v s="$soname" '$1 == s && /x86-64/ && !p {print $NF; p = 1}' "$tmp/ldcache")"
    [ -n "$path" ] || fail "/$bin: $soname is not in the ld.so cache"
    lib_path[$soname]="$path"
  done
done
# dpkg knows a file by the path its package ships (with or without /usr, after usrmerge): ask
# for every form at once (one dpkg -S, not one a library).
candidates=()
for soname in "${!lib_path[@]}"; do
  path="${lib_path[$soname]}"
  real="$(readlink -f "$path")"
  candidates+=("$real" "${real#/usr}" "$path" "/usr${path#/usr}")
done
dpkg -S "${candidates[@]}" >"$tmp/owners" 2>/dev/null || true
declare -A owner=()
while IFS= read -r line; do
  owner["${line#*: }"]="${line%%:*}"
done <"$tmp/owners"
for soname in "${!lib_path[@]}"; do
  path="${lib_path[$soname]}"
  real="$(readlink -f "$path")"
  pkg=""
  for p in "$real" "${real#/usr}" "$path" "/usr${path#/usr}"; do
    pkg="${owner[$p]:-}"
    [ -n "$pkg" ] && break
  done
  [ -n "$pkg" ] || fail "no Debian package holds $soname ($path)"
  if [[ "$dep_names" != *" $pkg "* && "$dep_names" != *" $soname "* ]]; then
    fail "the binaries need $soname from $pkg, which Depends lacks: $depends"
  fi
done
note "Depends covers the packages of all ${#lib_path[@]} libraries driftlabd and driftctl link"

# 4. Maintainer scripts and conffiles.
for s in postinst prerm postrm; do
  [ -f "$tmp/control/$s" ] || fail "no $s"
  [ "$(stat -c %a "$tmp/control/$s")" = 755 ] || fail "$s is not mode 0755"
  head -1 "$tmp/control/$s" | grep -qx '#!/bin/sh' || fail "$s does not start with #!/bin/sh"
  sh -n "$tmp/control/$s" || fail "$s: syntax error"
  grep -qx 'set -e' "$tmp/control/$s" || fail "$s lacks set -e"
done
if command -v shellcheck >/dev/null 2>&1; then
  shellcheck -s sh "$tmp/control/postinst" "$tmp/control/prerm" "$tmp/control/postrm" \
    || fail "shellcheck: maintainer scripts"
fi
[ -f "$tmp/control/md5sums" ] || fail "no md5sums"
[ -f "$tmp/control/conffiles" ] || fail "no conffiles"
etc_files="$(cd "$root" && find etc -type f | sed 's|^|/|' | sort)"
conffiles="$(sort "$tmp/control/conffiles")"
[ "$etc_files" = "$conffiles" ] || fail "conffiles ($conffiles) are not the files under /etc ($etc_files)"
grep -qx /etc/driftlab/driftlabd.conf "$tmp/control/conffiles" || fail "/etc/driftlab/driftlabd.conf is not a conffile"

# 5. Contents.
dpkg-deb -c "$deb" >"$tmp/contents"
required=(
  usr/bin/driftlabd usr/bin/driftctl usr/lib/driftlab/healthcheck
  lib/systemd/system/driftlabd.service lib/systemd/system/driftlab-dashboard.service
  etc/driftlab/driftlabd.conf etc/driftlab/dashboard.conf
  usr/lib/sysusers.d/driftlab.conf usr/lib/tmpfiles.d/driftlab.conf
  usr/lib/python3/dist-packages/driftlab/__init__.py usr/lib/python3/dist-packages/driftlab/client.py
  usr/lib/python3/dist-packages/driftlab/_stubs.py
  usr/lib/python3/dist-packages/driftlab/_generated/driftlab_pb2.py
  usr/lib/python3/dist-packages/driftlab/_generated/driftlab_pb2_grpc.py
  usr/lib/python3/dist-packages/driftlab/_generated/google/rpc/status_pb2.py
  usr/share/driftlab/dashboard/server.js usr/share/driftlab/dashboard/package.json
  usr/share/driftlab/dashboard/package-lock.json usr/share/driftlab/dashboard/public/index.html
  usr/share/driftlab/dashboard/public/app.js
  usr/share/driftlab/proto/driftlab/v1/driftlab.proto
  usr/share/driftlab/proto/google/rpc/status.proto usr/share/driftlab/proto/google/rpc/error_details.proto
  usr/share/doc/driftlab/copyright usr/share/doc/driftlab/changelog.gz
  usr/share/doc/driftlab/README.md usr/share/doc/driftlab/deploy.md
  usr/share/doc/driftlab/tracks/SOURCES.md
)
for f in "${required[@]}"; do
  [ -f "$root/$f" ] || fail "the package lacks /$f"
done
for f in usr/bin/driftlabd usr/bin/driftctl usr/lib/driftlab/healthcheck; do
  [ "$(stat -c %a "$root/$f")" = 755 ] || fail "/$f is not mode 0755"
done
if [ -n "$(awk '$2 != "root/root"' "$tmp/contents")" ]; then
  fail "files not owned by root/root: $(awk '$2 != "root/root"' "$tmp/contents" | head -3)"
fi
paths="$(awk '{print $6}' "$tmp/contents")"
forbidden='node_modules|__pycache__|\.pyc$|^\./usr/local|^\./var|^\./home|^\./tmp'
if grep -Eq "$forbidden" <<<"$paths"; then
  fail "the package holds what it must not: $(grep -E "$forbidden" <<<"$paths" | tr '\n' ' ')"
fi
if grep -Evq '^\./$|^\./(etc|lib|usr)(/|$)' <<<"$paths"; then
  fail "files outside /etc, /lib and /usr: $(grep -Ev '^\./$|^\./(etc|lib|usr)(/|$)' <<<"$paths" | tr '\n' ' ')"
fi
gzip -t "$root/usr/share/doc/driftlab/changelog.gz" || fail "changelog.gz is not gzip"

# 6. The extracted programs run.
"$root/usr/bin/driftlabd" --help >/dev/null 2>&1 || fail "driftlabd --help failed"
"$root/usr/bin/driftlabd" serve --help >/dev/null 2>&1 || fail "driftlabd serve --help failed"
"$root/usr/bin/driftctl" --help >/dev/null 2>&1 || fail "driftctl --help failed"
[[ "$("$root/usr/bin/driftlabd" version)" == "driftlabd $version "* ]] || fail "driftlabd version does not say $version"
"$root/usr/lib/driftlab/healthcheck" --help >/dev/null || fail "healthcheck --help failed"
(cd "$tmp" && env -u DRIFTLAB_PY_STUBS PYTHONDONTWRITEBYTECODE=1 \
   PYTHONPATH="$root/usr/lib/python3/dist-packages" /usr/bin/python3 -c '
import sys, driftlab
from driftlab import _stubs
want = sys.argv[1]
assert _stubs.pb.__file__.startswith(want), (_stubs.pb.__file__, want)
assert _stubs.status_pb2.__file__.startswith(want), _stubs.status_pb2.__file__
driftlab.Client
' "$root/usr/lib/python3/dist-packages/driftlab/_generated/") \
  || fail "the packaged Python client does not import its packaged stubs"

# 7. The units: systemd-analyze verify (not one line of output) and security.
mkdir -p "$tmp/units"
units=(driftlabd.service)
sed "s|/usr/bin/driftlabd|$root/usr/bin/driftlabd|g" \
  "$root/lib/systemd/system/driftlabd.service" >"$tmp/units/driftlabd.service"
if [ -x /usr/bin/node ]; then
  sed "s|/usr/share/driftlab/|$root/usr/share/driftlab/|g" \
    "$root/lib/systemd/system/driftlab-dashboard.service" >"$tmp/units/driftlab-dashboard.service"
  units+=(driftlab-dashboard.service)
else
  note "no /usr/bin/node: driftlab-dashboard.service not verified"
fi
for u in "${units[@]}"; do
  if ! out="$(cd "$tmp/units" && systemd-analyze verify "$tmp/units/$u" 2>&1)" || [ -n "$out" ]; then
    echo "$out" >&2
    fail "systemd-analyze verify $u is not clean"
  fi
  score="$(systemd-analyze security --offline=yes "$tmp/units/$u" 2>/dev/null \
           | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')"
  [ -n "$score" ] || fail "systemd-analyze security gave no exposure level for $u"
  note "$u: systemd-analyze verify clean, exposure $score"
  awk -v s="$score" 'BEGIN {exit !(s <= 2.0)}' || fail "$u: exposure $score is above 2.0"
done
unit="$root/lib/systemd/system/driftlabd.service"
conf="$root/etc/driftlab/driftlabd.conf"
for want in 'User=driftlab' 'StateDirectory=driftlab' 'ConfigurationDirectory=driftlab' \
            'EnvironmentFile=-/etc/driftlab/driftlabd.conf' 'KillSignal=SIGTERM' 'Restart=on-failure' \
            'NoNewPrivileges=yes' 'ProtectSystem=strict' 'CapabilityBoundingSet=' \
            'MemoryDenyWriteExecute=yes'; do
  grep -qx "$want" "$unit" || fail "driftlabd.service lacks $want"
done
# shellcheck disable=SC2016  # $DRIFTLABD_ARGS is the text of the unit, not a shell variable.
grep -qx 'ExecStart=/usr/bin/driftlabd serve --db /var/lib/driftlab/driftlab.db $DRIFTLABD_ARGS' "$unit" \
  || fail "driftlabd.service: unexpected ExecStart"
args="$(sed -n 's/^DRIFTLABD_ARGS="\(.*\)"$/\1/p' "$conf")"
[ -n "$args" ] || fail "driftlabd.conf sets no DRIFTLABD_ARGS"
[[ " $args " == *" --listen 127.0.0.1:50051 "* ]] || fail "driftlabd.conf does not listen on 127.0.0.1:50051: $args"
stop_s="$(sed -n 's/^TimeoutStopSec=\([0-9]*\)s\{0,1\}$/\1/p' "$unit")"
grace_s="$(echo " $args " | sed -n 's/.* --grace \([0-9.]*\) .*/\1/p')"
grace_s="${grace_s:-10}"
awk -v t="$stop_s" -v g="$grace_s" 'BEGIN {exit !(t != "" && t >= g + 5)}' \
  || fail "TimeoutStopSec (${stop_s:-unset}) is not at least --grace ($grace_s s) + 5 s"

# 8. The packaged server, started as the unit starts it, inside the unit's seccomp filters.
state="$tmp/state"
sandbox_for "$unit" "$state"
# shellcheck disable=SC2086  # DRIFTLABD_ARGS is split into words, as systemd splits $VAR.
set -- ${args/127.0.0.1:50051/127.0.0.1:0}
"${sandbox[@]}" -- "$root/usr/bin/driftlabd" serve --db "$state/driftlab.db" "$@" 2>"$tmp/serve.err" &
srv_pid=$!
addr="$(serving_address "$tmp/serve.err" "$srv_pid")"
[ -n "$addr" ] || { cat "$tmp/serve.err" >&2; fail "the packaged driftlabd did not start"; }
"$root/usr/lib/driftlab/healthcheck" --server "$addr" >/dev/null || fail "the packaged health check failed on $addr"
"$root/usr/bin/driftctl" --server "$addr" tracks >/dev/null || fail "driftctl tracks failed against the packaged server"
kill -TERM "$srv_pid"
rc=0
wait "$srv_pid" || rc=$?
srv_pid=""
[ "$rc" -eq 0 ] || { cat "$tmp/serve.err" >&2; fail "driftlabd exited $rc on SIGTERM"; }
[ -f "$state/driftlab.db" ] || fail "no database in the state directory"

note "passed in $((SECONDS - t0)) s"
