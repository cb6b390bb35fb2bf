#!/usr/bin/env bash
# slurm_cluster_test: the Slurm executor (issue 14) end to end on a real one-node cluster on
# loopback (scripts/slurm_cluster.sh: munged, slurmctld and slurmd from Debian's munge and
# slurm-wlm). `driftlabd serve --executor slurm` runs, each as a batch job running
# `driftlabd worker`: (a) a plan job; (b) a short train job with checkpoints and explicit
# resources; (c) a long train job, cancelled while it trains (scancel; it checkpoints where it
# stopped); (d) a long train job whose worker gets SIGKILL (interrupted), then resumed from its
# checkpoint in the same run; (e) a train job that outlives a server restart (the new server
# re-attaches, the worker retries). Then the store, read with sqlite3 after the server stopped,
# and Slurm's own view of each batch job; no process of the test is left behind. About 70 to
# 100 s on two cores.
#
# Needs root (slurmd runs jobs as their users), munge, slurm-wlm, sqlite3 and python3. Exit 77
# (ctest: skipped) with the reason where Slurm cannot start here or the node is too small for
# the jobs' derived resources (2 CPUs, 4096 MiB). Runs one cluster: do not run two at once.
# usage: slurm_cluster_test.sh [BIN_DIR]   (default: the source tree's build/bin)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$(cd "$here/.." && pwd)"
bin="$(cd "${1:-$src/build/bin}" && pwd)"
# The Slurm commands (sbatch, squeue, scancel, scontrol, sinfo) and daemons are in /usr/bin and
# /usr/sbin on Debian; ctest may run with a narrower PATH.
PATH="$PATH:/usr/bin:/usr/sbin"
python=/usr/bin/python3

tmp="$(mktemp -d /tmp/driftlab_slurm_test.XXXXXX)"
chmod 0755 "$tmp"
cluster="$tmp/cluster"
shared="$tmp/shared"
db="$tmp/driftlab.db"
srv_pid=""
srv_log=""
addr=""
cluster_started=0  # slurm_cluster.sh start ran: stop it (a partial start too)
cluster_up=0       # and it succeeded: Slurm answers
t0=$SECONDS

note() { echo "slurm_cluster_test: [$((SECONDS - t0)) s] $*"; }

# The logs a failure needs: the server's, every batch job's output, Slurm's view.
dump_logs() {
  local f
  for f in "$tmp"/serve.*.err; do
    [ -f "$f" ] || continue
    echo "--- $(basename "$f") (driftlabd serve's stderr)" >&2
    sed 's/^/  /' "$f" >&2
  done
  for f in "$shared"/jobs/*/slurm-*.out; do
    [ -f "$f" ] || continue
    echo "--- ${f#"$shared"/} (batch job output, last 40 lines)" >&2
    tail -n 40 "$f" | sed 's/^/  /' >&2
  done
  if [ "$cluster_up" = 1 ]; then
    echo "--- squeue --states=all" >&2
    timeout 10 squeue --states=all -o '%i %j %T %r %N %M' 2>&1 | sed 's/^/  /' >&2 || true
    echo "--- slurmctld.log (last 20 lines)" >&2
    tail -n 20 "$cluster/log/slurmctld.log" 2>/dev/null | sed 's/^/  /' >&2 || true
  fi
}

fail() {
  echo "slurm_cluster_test: FAIL: $*" >&2
  dump_logs
  exit 1
}

# This cluster's job step daemons: a slurmstepd names no file of $tmp, its environment does.
our_stepds() {
  local pid
  for pid in $(pgrep -x slurmstepd || true); do
    tr '\0' '\n' <"/proc/$pid/environ" 2>/dev/null | grep -qx "SLURM_CONF=$cluster/slurm.conf" && echo "$pid"
  done
  return 0
}

# Stops everything this test started, in an order that leaves nothing behind: the batch jobs
# still queued or running first (their workers end with them; Slurm kills a worker KillWait =
# 10 s after its SIGTERM) and their step daemons (which outlive a slurmd stopped too early),
# then the server, then the cluster's daemons. Whatever is still alive after that is killed and
# named in `leftovers`. Idempotent.
leftovers=""
teardown() {
  local i ids pid
  if [ "$cluster_up" = 1 ]; then
    ids="$(timeout 10 squeue -h -o '%i' 2>/dev/null | tr '\n' ' ' || true)"
    if [ -n "${ids// /}" ]; then
      # shellcheck disable=SC2086  # one argument per id
      timeout 10 scancel $ids 2>/dev/null || true
      for ((i = 0; i < 100; i++)); do
        [ -z "$(timeout 10 squeue -h -o '%i' 2>/dev/null || true)" ] && break
        sleep 0.2
      done
    fi
    for ((i = 0; i < 50; i++)); do
      [ -z "$(our_stepds)" ] && break
      sleep 0.2
    done
  fi
  if [ -n "$srv_pid" ]; then
    kill -TERM "$srv_pid" 2>/dev/null || true
    for ((i = 0; i < 100; i++)); do kill -0 "$srv_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$srv_pid" 2>/dev/null || true
    wait "$srv_pid" 2>/dev/null || true
    srv_pid=""
  fi
  if [ "$cluster_started" = 1 ]; then
    bash "$src/scripts/slurm_cluster.sh" stop "$cluster" >/dev/null 2>&1 || true
    cluster_started=0
    cluster_up=0
  fi
  # The daemons and workers name $tmp on their command lines (files, --token-file).
  for pid in $(our_stepds) $(pgrep -f -- "$tmp/" || true); do
    leftovers+="$(ps -o pid=,args= -p "$pid" 2>/dev/null || true)"$'\n'
    kill -KILL "$pid" 2>/dev/null || true
  done
}

cleanup() {
  teardown
  rm -rf "$tmp"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

for b in driftlabd driftctl; do
  [ -x "$bin/$b" ] || fail "$bin/$b not found (build first: ./driftlab build)"
done
command -v sqlite3 >/dev/null 2>&1 || fail "sqlite3 not found (Debian package sqlite3, deploy/debian-packages.txt)"
[ -x "$python" ] || fail "$python not found"

# ----- The cluster -------------------------------------------------------------------------------

note "starting a one-node Slurm cluster in $cluster"
cluster_started=1
rc=0
bash "$src/scripts/slurm_cluster.sh" start "$cluster" >"$tmp/cluster.out" 2>"$tmp/cluster.err" || rc=$?
if [ "$rc" -eq 3 ]; then
  echo "slurm_cluster_test: SKIP: Slurm cannot start here: $(sed 's/^slurm_cluster: \(cannot start here: \)\{0,1\}//' "$tmp/cluster.err")"
  exit 77
fi
[ "$rc" -eq 0 ] || fail "scripts/slurm_cluster.sh start exited $rc: $(cat "$tmp/cluster.err")"
cluster_up=1
export SLURM_CONF="$cluster/slurm.conf"
read -r node_cpus node_mem_mib < <(sinfo -h -N -o '%c %m' | head -n 1)
if [ "${node_cpus:-0}" -lt 2 ] || [ "${node_mem_mib:-0}" -lt 4096 ]; then
  echo "slurm_cluster_test: SKIP: the one-node cluster has ${node_cpus:-?} CPU(s) and" \
    "${node_mem_mib:-?} MiB; a train job asks Slurm for 2 CPUs and 4096 MiB"
  exit 77
fi
note "cluster up (node $(hostname -s): $node_cpus CPUs, $node_mem_mib MiB)"

# ----- The server --------------------------------------------------------------------------------

port="$("$python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
# shellcheck source=../deploy/tests/serving.sh source-path=SCRIPTDIR
. "$src/deploy/tests/serving.sh"

# start_server N: driftlabd serve --executor slurm on the test's port and database, its stderr in
# serve.N.err. A short heartbeat and a fast squeue poll keep the test quick. No step waits for the
# worker timeout; it stays at the default, 30 s, because a worker that retried a restarting server
# may take several seconds to reach the new one (its retry backoff and gRPC's reconnect backoff).
start_server() {
  srv_log="$tmp/serve.$1.err"
  "$bin/driftlabd" serve --listen "127.0.0.1:$port" --db "$db" --data-dir "$tmp/data" \
    --executor slurm --advertise "127.0.0.1:$port" --shared-dir "$shared" --slurm-poll 0.5 \
    --worker-heartbeat 1 --worker-timeout 30 --grace 5 2>"$srv_log" &
  srv_pid=$!
  addr="$(serving_address "$srv_log" "$srv_pid")"
  [ "$addr" = "127.0.0.1:$port" ] || fail "driftlabd serve --executor slurm did not start on 127.0.0.1:$port"
  grep -q "Slurm executor advertising 127.0.0.1:$port" "$srv_log" \
    || fail "the server does not say it runs the Slurm executor"
}

# stop_server: SIGTERM; the server must end with 0 within 20 s.
stop_server() {
  local i rc=0
  kill -TERM "$srv_pid"
  for ((i = 0; i < 200; i++)); do kill -0 "$srv_pid" 2>/dev/null || break; sleep 0.1; done
  kill -0 "$srv_pid" 2>/dev/null && fail "driftlabd did not stop within 20 s of SIGTERM"
  wait "$srv_pid" || rc=$?
  srv_pid=""
  [ "$rc" -eq 0 ] || fail "driftlabd exited $rc on SIGTERM"
}

start_server 1
note "driftlabd serve --executor slurm on $addr"
ctl=("$bin/driftctl" --server "$addr")
info="$("${ctl[@]}" info)" || fail "driftctl info failed"
[[ "$info" == *slurm* ]] || fail "driftctl info does not name the Slurm executor: $info"

# ----- Helpers -----------------------------------------------------------------------------------

# fields jobs|runs N FIELD...: the fields (dotted paths into `driftctl --json jobs|runs show N`),
# one per line; "" for an absent one, true/false for a boolean.
fields() {
  local what="$1" n="$2"
  shift 2
  "${ctl[@]}" --json "$what" show "$n" | "$python" -c '
import json, sys
record = json.load(sys.stdin)
for path in sys.argv[1:]:
    v = record
    for k in path.split("."):
        v = v.get(k, "") if isinstance(v, dict) else ""
    print(str(v).lower() if isinstance(v, bool) else v)' "$@"
}
jf() { fields jobs "$@"; }

# wait_until SECONDS WHAT COMMAND...: runs COMMAND every 0.25 s until it succeeds; fails with
# WHAT after SECONDS.
wait_until() {
  local limit="$1" what="$2" start=$SECONDS
  shift 2
  until "$@"; do
    ((SECONDS - start < limit)) || fail "$what: not within $limit s"
    sleep 0.25
  done
}

job_state_is() { [ "$(jf "$1" state)" = "JOB_STATE_$2" ]; }

# The worker of JOB runs and reports: Slurm says RUNNING and a heartbeat has arrived.
worker_reports() {
  local f
  mapfile -t f < <(jf "$1" state execution.slurm_state execution.last_heartbeat_time)
  [ "${f[0]}" = JOB_STATE_RUNNING ] && [ "${f[1]}" = RUNNING ] && [ -n "${f[2]}" ]
}

# The running train JOB has reported a checkpoint: its worker is past planning, training.
has_checkpoint() { [ "$(jf "$1" train_result.checkpoint_episode)" -ge 1 ] 2>/dev/null; }

# job_number OUTPUT_FILE: N of the first "jobs/N" that driftctl printed.
job_number() { grep -o -m 1 'jobs/[0-9]*' "$1" | head -n 1 | cut -d/ -f2; }

# detach OUT ARGS...: driftctl ARGS --detach, its output in OUT; sets `job` to the job's number.
detach() {
  local out="$1"
  shift
  "${ctl[@]}" "$@" --detach >"$out" 2>&1 || { cat "$out" >&2; fail "driftctl $* --detach failed"; }
  job="$(job_number "$out")"
  [ -n "$job" ] || { cat "$out" >&2; fail "driftctl $* --detach named no job"; }
}

slurm_state() { timeout 10 squeue -h --states=all -j "$1" -o '%T' 2>/dev/null || true; }

# A train job long enough to be stopped from outside (an episode takes 0.1 to 0.2 s here).
long_train=(train --preset mlt-tgrl --track senato --episodes 100000 --checkpoint-every 10)

# ----- (a) A plan job ----------------------------------------------------------------------------

"${ctl[@]}" plan --track senato --ds 2 >"$tmp/a.out" 2>&1 || { cat "$tmp/a.out" >&2; fail "(a) plan job failed"; }
ja="$(job_number "$tmp/a.out")"
[ -n "$ja" ] || fail "(a) driftctl plan named no job"
"${ctl[@]}" jobs show "$ja" >"$tmp/a.show"
grep -Eq '^executor +slurm, batch job [0-9]+ \(COMPLETED\) on [^ ,]+, attempt 1' "$tmp/a.show" \
  || { cat "$tmp/a.show" >&2; fail "(a) jobs show $ja does not say slurm, a batch job, COMPLETED, attempt 1"; }
mapfile -t fa < <(jf "$ja" execution.slurm_job_id plan_result.plan plan_result.lap plan_result.converged)
sa="${fa[0]}"
[ "$(slurm_state "$sa")" = COMPLETED ] || fail "(a) squeue says batch job $sa is '$(slurm_state "$sa")', not COMPLETED"
[ "${fa[3]}" = true ] || fail "(a) the plan did not converge"
"${ctl[@]}" plans show "${fa[1]}" >/dev/null || fail "(a) plans show ${fa[1]} failed"
"${ctl[@]}" laps show "${fa[2]}" >/dev/null || fail "(a) laps show ${fa[2]} failed"
[ -f "$shared/jobs/$ja/slurm-$sa.out" ] || fail "(a) no batch output $shared/jobs/$ja/slurm-$sa.out"
note "(a) plan job jobs/$ja: batch job $sa COMPLETED, ${fa[1]}, ${fa[2]}"

# ----- (b) A short train job with checkpoints and explicit resources ------------------------------

"${ctl[@]}" train --preset mlt-tgrl --track senato --episodes 6 --checkpoint-every 2 \
  --cpus 1 --memory-mib 1500 --time-limit 10m >"$tmp/b.out" 2>&1 \
  || { cat "$tmp/b.out" >&2; fail "(b) short train job failed"; }
jb="$(job_number "$tmp/b.out")"
mapfile -t fb < <(jf "$jb" execution.slurm_job_id execution.slurm_state run train_result.episodes_done \
  train_result.has_checkpoint train_result.checkpoint_episode)
sb="${fb[0]}"
rb="${fb[2]#runs/}"
[ "${fb[1]}" = COMPLETED ] || fail "(b) jobs/$jb's batch job $sb is '${fb[1]}', not COMPLETED"
[[ "${fb[3]}" == 6 && "${fb[4]}" == true && "${fb[5]}" == 6 ]] \
  || fail "(b) jobs/$jb: episodes ${fb[3]}, checkpoint ${fb[4]} at episode ${fb[5]}; want 6, true, 6"
[ -n "$(find "$shared/runs/$rb" -type f 2>/dev/null | head -n 1)" ] \
  || fail "(b) no checkpoint under --shared-dir: $shared/runs/$rb is empty or missing"
# What the job asked Slurm for: its own resources.
scontrol -o show job "$sb" >"$tmp/b.scontrol" || fail "(b) scontrol show job $sb failed"
for want in NumCPUs=1 TimeLimit=00:10:00 mem=1500M; do
  grep -q -- "$want" "$tmp/b.scontrol" || { cat "$tmp/b.scontrol" >&2; fail "(b) batch job $sb lacks $want"; }
done
note "(b) train job jobs/$jb: 6 episodes, checkpoint at 6, batch job $sb with 1 CPU, 1500 MiB, 10 min"

# ----- (c) A long train job, cancelled while it trains --------------------------------------------

detach "$tmp/c.out" "${long_train[@]}"
jc="$job"
wait_until 90 "(c) jobs/$jc's first checkpoint" has_checkpoint "$jc"
mapfile -t fc < <(jf "$jc" execution.slurm_job_id run)
sc="${fc[0]}"
rc_run="${fc[1]#runs/}"
# Without resources of its own, a train job asks for the derived ones: 2 CPUs, 4096 MiB, 24 h.
scontrol -o show job "$sc" >"$tmp/c.scontrol" || fail "(c) scontrol show job $sc failed"
for want in NumCPUs=2 TimeLimit=1-00:00:00 mem=4G; do
  grep -q -- "$want" "$tmp/c.scontrol" || { cat "$tmp/c.scontrol" >&2; fail "(c) batch job $sc lacks $want"; }
done
"${ctl[@]}" jobs cancel "$jc" >/dev/null || fail "(c) jobs cancel $jc failed"
cancel_at=$SECONDS
wait_until 30 "(c) jobs/$jc cancelled" job_state_is "$jc" CANCELLED
mapfile -t fc < <(jf "$jc" execution.slurm_state error.message)
[ "${fc[0]}" = CANCELLED ] || fail "(c) jobs/$jc says its batch job $sc is '${fc[0]}', not CANCELLED"
[ "$(slurm_state "$sc")" = CANCELLED ] || fail "(c) squeue says batch job $sc is '$(slurm_state "$sc")', not CANCELLED"
[ "${fc[1]}" = "cancelled by a client" ] || fail "(c) jobs/$jc's error: ${fc[1]}"
note "(c) train job jobs/$jc cancelled $((SECONDS - cancel_at)) s after jobs cancel: batch job $sc CANCELLED"

# ----- (d) A worker killed with SIGKILL, then the run resumed from its checkpoint -----------------

detach "$tmp/d.out" "${long_train[@]}"
jd="$job"
wait_until 90 "(d) jobs/$jd's first checkpoint" has_checkpoint "$jd"
mapfile -t fd < <(jf "$jd" execution.slurm_job_id run)
sd="${fd[0]}"
rd="${fd[1]#runs/}"
# The worker is the batch script itself (it execs driftlabd worker). The pattern names this
# server and this job: it matches neither this script nor another server's workers.
mapfile -t wpids < <(pgrep -f -- "driftlabd worker --server $addr --job $jd --token-file" || true)
[ "${#wpids[@]}" -eq 1 ] || fail "(d) found ${#wpids[@]} worker processes of jobs/$jd, not 1"
kill -KILL "${wpids[0]}"
kill_at=$SECONDS
wait_until 30 "(d) jobs/$jd interrupted after its worker's SIGKILL" job_state_is "$jd" INTERRUPTED
mapfile -t fd < <(jf "$jd" execution.slurm_state error.message)
[ "${fd[0]}" = FAILED ] || fail "(d) jobs/$jd says its batch job $sd is '${fd[0]}', not FAILED"
[[ "${fd[1]}" == *"Slurm batch job $sd ended (FAILED on "*"without its worker reporting the end"* ]] \
  || fail "(d) jobs/$jd's error: ${fd[1]}"
mapfile -t fr < <(fields runs "$rd" state has_checkpoint checkpoint_episode)
ck="${fr[2]}"
[[ "${fr[0]}" == JOB_STATE_INTERRUPTED && "${fr[1]}" == true && "$ck" -ge 10 ]] \
  || fail "(d) runs/$rd: ${fr[0]}, checkpoint ${fr[1]} at episode $ck"
note "(d) train job jobs/$jd interrupted $((SECONDS - kill_at)) s after its worker's SIGKILL; runs/$rd has a checkpoint at episode $ck"
# Past the episodes the killed worker may have sent beyond its checkpoint (fewer than 10).
total=$((ck + 15))
"${ctl[@]}" train --resume "$rd" --episodes "$total" >"$tmp/d2.out" 2>&1 \
  || { cat "$tmp/d2.out" >&2; fail "(d) train --resume $rd failed"; }
jd2="$(job_number "$tmp/d2.out")"
mapfile -t fd2 < <(jf "$jd2" run execution.slurm_state train_result.episodes_done train_result.checkpoint_episode)
[ "${fd2[0]}" = "runs/$rd" ] || fail "(d) the resumed jobs/$jd2 ran in ${fd2[0]}, not runs/$rd"
[ "${fd2[1]}" = COMPLETED ] || fail "(d) the resumed jobs/$jd2's batch job is '${fd2[1]}', not COMPLETED"
[[ "${fd2[2]}" == "$total" && "${fd2[3]}" == "$total" ]] \
  || fail "(d) the resumed jobs/$jd2: ${fd2[2]} episodes, checkpoint at ${fd2[3]}; want $total"
"${ctl[@]}" jobs watch "$jd2" >"$tmp/d2.watch" 2>&1 || fail "(d) jobs watch $jd2 failed"
grep -Eq "resuming after episode $ck( |\$)" "$tmp/d2.watch" \
  || { grep -m 3 resuming "$tmp/d2.watch" >&2; fail "(d) jobs/$jd2 did not resume after episode $ck"; }
note "(d) train --resume runs/$rd: jobs/$jd2 went on from episode $ck to $total"

# ----- (e) A server restart while a train job runs -----------------------------------------------

detach "$tmp/e.out" train --preset mlt-tgrl --track senato --episodes 60 --checkpoint-every 10
je="$job"
wait_until 60 "(e) jobs/$je's worker reporting from a RUNNING batch job" worker_reports "$je"
se="$(jf "$je" execution.slurm_job_id)"
stop_server
grep -qx "driftlabd: stopped" "$srv_log" || fail "(e) the server did not stop cleanly: $(tail -n 1 "$srv_log")"
[ "$(slurm_state "$se")" = RUNNING ] || fail "(e) batch job $se is '$(slurm_state "$se")' with the server stopped, not RUNNING"
note "(e) server stopped with jobs/$je running; batch job $se runs on"
start_server 2
wait_until 90 "(e) jobs/$je succeeded after the restart" job_state_is "$je" SUCCEEDED
mapfile -t fe < <(jf "$je" execution.slurm_job_id execution.slurm_state execution.attempt \
  train_result.episodes_done train_result.checkpoint_episode)
[[ "${fe[0]}" == "$se" && "${fe[2]}" == 1 ]] || fail "(e) jobs/$je: batch job ${fe[0]}, attempt ${fe[2]}; want $se, 1"
[[ "${fe[1]}" == COMPLETED && "${fe[3]}" == 60 && "${fe[4]}" == 60 ]] \
  || fail "(e) jobs/$je: batch job ${fe[1]}, ${fe[3]} episodes, checkpoint at ${fe[4]}"
"${ctl[@]}" jobs watch "$je" >"$tmp/e.watch" 2>&1 || fail "(e) jobs watch $je failed"
grep -q "re-attached to Slurm batch job $se" "$tmp/e.watch" \
  || { grep -v 'episode [0-9]*/' "$tmp/e.watch" >&2; fail "(e) jobs/$je's events do not say it was re-attached"; }
grep -q "the server answers again" "$shared/jobs/$je/slurm-$se.out" \
  || fail "(e) the worker of jobs/$je does not say the server answered again"
note "(e) jobs/$je re-attached by the restarted server and succeeded (60 episodes)"

# ----- The store and Slurm, after the server stopped ---------------------------------------------

stop_server
q() { sqlite3 -batch -noheader "$db" "$1"; }
# The job's state, executor, batch job id and Slurm state; its run's state.
check_job() {
  local n="$1" state="$2" slurm="$3" row
  row="$(q "SELECT j.state, j.executor, j.slurm_job_id <> '', j.slurm_state, r.status
            FROM jobs j JOIN runs r ON r.id = j.run_id WHERE j.number = $n")"
  [ "$row" = "$state|slurm|1|$slurm|$state" ] \
    || fail "store: jobs/$n is '$row', not '$state|slurm|1|$slurm|$state' (state|executor|has batch job|Slurm state|run state)"
}
check_job "$ja" succeeded COMPLETED
check_job "$jb" succeeded COMPLETED
check_job "$jc" cancelled CANCELLED
# jobs/$jd's run is runs/$rd, which the resume took to succeeded.
row="$(q "SELECT state, executor, slurm_job_id, slurm_state FROM jobs WHERE number = $jd")"
[ "$row" = "interrupted|slurm|$sd|FAILED" ] || fail "store: jobs/$jd is '$row'"
check_job "$jd2" succeeded COMPLETED
check_job "$je" succeeded COMPLETED
[ "$(q "SELECT count(*) FROM jobs WHERE executor <> 'slurm' OR slurm_job_id = ''")" = 0 ] \
  || fail "store: a job without executor slurm and a batch job id"
[ "$(q "SELECT count(*) FROM jobs WHERE state IN ('queued', 'running')")" = 0 ] \
  || fail "store: jobs left queued or running: $(q "SELECT number, state FROM jobs WHERE state IN ('queued', 'running')")"
[ "$(q "SELECT count(*) FROM runs WHERE status IN ('queued', 'running')")" = 0 ] \
  || fail "store: runs left queued or running: $(q "SELECT id, status FROM runs WHERE status IN ('queued', 'running')")"
plan_id="${fa[1]#plans/}"
lap_id="${fa[2]#laps/}"
[ "$(q "SELECT track, converged FROM plans WHERE id = $plan_id")" = "senato|1" ] || fail "store: plans/$plan_id"
[ "$(q "SELECT track, method <> '' FROM laps WHERE id = $lap_id")" = "senato|1" ] || fail "store: laps/$lap_id"
# episodes RUN [WHERE]: rows, distinct episodes and the last one of RUN's episode_return metric.
episodes() {
  q "SELECT count(*), count(DISTINCT step), coalesce(max(step), -1) FROM metrics
     WHERE run_id = $1 AND key = 'episode_return' ${2:+AND $2}"
}
last_checkpoint() { q "SELECT max(episode) FROM checkpoints WHERE run_id = $1"; }
# runs/$rb and the restarted job's run: every episode once, a checkpoint at the last.
re="$(q "SELECT run_id FROM jobs WHERE number = $je")"
for want in "$rb 6" "$re 60"; do
  read -r r n <<<"$want"
  [ "$(episodes "$r")" = "$n|$n|$((n - 1))" ] || fail "store: runs/$r's episodes: '$(episodes "$r")' (rows|episodes|last), want $n"
  [ "$(last_checkpoint "$r")" = "$n" ] || fail "store: runs/$r's last checkpoint is at '$(last_checkpoint "$r")', not $n"
  # Written by the worker, on the shared directory.
  path="$(q "SELECT path FROM checkpoints WHERE run_id = $r ORDER BY episode DESC LIMIT 1")"
  [[ "$path" == "$shared/runs/$r/"* && -e "$path" ]] || fail "store: runs/$r's last checkpoint '$path' is not a file under $shared/runs/$r"
done
# The cancelled run: a checkpoint where it stopped (the worker checkpoints on SIGTERM).
[ "$(episodes "$rc_run" | cut -d'|' -f2)" = "$(last_checkpoint "$rc_run")" ] \
  || fail "store: cancelled runs/$rc_run: episodes '$(episodes "$rc_run")', last checkpoint at '$(last_checkpoint "$rc_run")'"
# runs/$rd: episodes 0 .. ck-1 once each (the killed job's: the resume did not start over), ck ..
# total-1 each (the resume's; the killed worker may have sent some of them too), a checkpoint at
# total.
[ "$(episodes "$rd" "step < $ck")" = "$ck|$ck|$((ck - 1))" ] \
  || fail "store: runs/$rd before episode $ck: '$(episodes "$rd" "step < $ck")' (rows|episodes|last)"
[ "$(episodes "$rd" "step >= $ck" | cut -d'|' -f2,3)" = "$((total - ck))|$((total - 1))" ] \
  || fail "store: runs/$rd from episode $ck: '$(episodes "$rd" "step >= $ck")' (rows|episodes|last), want $total in all"
[ "$(last_checkpoint "$rd")" = "$total" ] || fail "store: runs/$rd's last checkpoint is at '$(last_checkpoint "$rd")', not $total"
[ "$(q "PRAGMA integrity_check")" = ok ] || fail "store: integrity_check"
# Slurm's view: every batch job ended, each as the store says.
while IFS='|' read -r n sid sstate; do
  [ "$(slurm_state "$sid")" = "$sstate" ] || fail "squeue says batch job $sid (jobs/$n) is '$(slurm_state "$sid")', the store '$sstate'"
done < <(q "SELECT number, slurm_job_id, slurm_state FROM jobs ORDER BY number")
[ -z "$(timeout 10 squeue -h -o '%i')" ] || fail "batch jobs still queued or running"
note "store: $(q "SELECT count(*) FROM jobs") jobs and their runs as expected; squeue agrees"

# ----- Nothing left behind -----------------------------------------------------------------------

teardown
[ -z "${leftovers//$'\n'/}" ] || fail "processes left behind (killed now):"$'\n'"$leftovers"
note "passed in $((SECONDS - t0)) s"
