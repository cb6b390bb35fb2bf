"""driftctl (client/cli) end to end against the real server, including its exit codes."""
import datetime
import json
import os
import re
import socket
import subprocess
import sys

import pytest

from conftest import BIN_DIR, ROOT

DRIFTCTL = os.path.join(BIN_DIR, "driftctl")


def ctl(server, *args, stdin=None, server_target=None, env=None):
    full_env = dict(os.environ, DRIFTLAB_SERVER=server_target or server.target, **(env or {}))
    return subprocess.run([DRIFTCTL, *args], input=stdin, capture_output=True, text=True,
                          env=full_env, timeout=180)


def ctl_json(server, *args):
    """Runs driftctl --json and returns its one JSON line."""
    r = ctl(server, "--json", *args)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def number(name):
    """The bare number of "jobs/3"."""
    return name.split("/", 1)[1]


def test_plan_waits_and_prints_json(server):
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2")
    assert job["state"] == "JOB_STATE_SUCCEEDED" and job["name"].startswith("jobs/")
    assert job["plan_result"]["plan"].startswith("plans/")
    lap = job["plan_result"]["lap"]
    r = ctl(server, "--json", "laps", "list", "--track", "straight", "--method", "mlt-plan")
    assert r.returncode == 0, r.stderr
    assert lap in [json.loads(line)["name"] for line in r.stdout.splitlines()]
    r = ctl(server, "laps", "export", number(lap))
    assert r.returncode == 0, r.stderr
    rows = r.stdout.splitlines()
    assert rows[0].startswith("s_m,x_m,y_m") and "offset_m" in rows[0] and len(rows) > 10


def test_bare_and_full_names(server):
    # A bare track and experiment, then the full names: the same request either way.
    a = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--experiment", "names",
                 "--detach")
    b = ctl_json(server, "plan", "--track", "tracks/straight", "--ds", "2", "--experiment",
                 "experiments/names", "--detach")
    for job in (a, b):
        assert job["spec"]["plan"]["track"]["track"] == "tracks/straight"
        assert job["experiment"] == "experiments/names"
    for job in (a, b):
        assert ctl(server, "jobs", "watch", number(job["name"])).returncode == 0
    # jobs show 3 and jobs show jobs/3 are the same call.
    bare = ctl(server, "jobs", "show", number(a["name"]))
    full = ctl(server, "jobs", "show", a["name"])
    assert bare.returncode == 0 and full.returncode == 0, bare.stderr + full.stderr
    assert bare.stdout == full.stdout and a["name"] in bare.stdout
    for experiment in ("names", "experiments/names"):
        r = ctl(server, "jobs", "list", "--experiment", experiment)
        assert r.returncode == 0, r.stderr
        listed = [line.split()[0] for line in r.stdout.splitlines()]
        assert sorted(listed) == sorted([a["name"], b["name"]])
        r = ctl(server, "--json", "runs", "list", "--experiment", experiment)
        assert r.returncode == 0, r.stderr
        runs = [json.loads(line)["name"] for line in r.stdout.splitlines()]
        assert sorted(runs) == sorted([a["run"], b["run"]])


def test_optional_flags_set_only_when_given(server):
    # --margin 0 sends a zero margin; an absent --mu leaves mu unset (the server's default).
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--margin", "0",
                   "--detach")
    plan = job["spec"]["plan"]
    assert plan["boundary_margin_m"] == 0 and plan["ds_m"] == 2
    assert "mu" not in plan and "max_speed_mps" not in plan and "threads" not in plan
    default = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--detach")
    assert "boundary_margin_m" not in default["spec"]["plan"]
    assert ctl(server, "jobs", "watch", job["name"]).returncode == 0
    assert ctl(server, "jobs", "watch", default["name"]).returncode == 0
    # The server saw a zero margin, not its 0.05 m default.
    run = ctl_json(server, "runs", "show", job["run"])
    assert run["spec"]["plan"]["boundary_margin_m"] == 0
    assert float(run["params"]["boundary_margin_m"]) == 0
    run = ctl_json(server, "runs", "show", default["run"])
    assert float(run["params"]["boundary_margin_m"]) > 0

    # --episodes 0 trains zero episodes, --seed 0 is seed 0.
    job = ctl_json(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes", "0",
                   "--seed", "0")
    assert job["state"] == "JOB_STATE_SUCCEEDED", job
    assert job.get("train_result", {}).get("episodes_done", 0) == 0
    run = ctl_json(server, "runs", "show", number(job["run"]))
    train = run["spec"]["train"]
    assert train["episodes"] == 0 and int(train["seed"]) == 0 and train["preset"] == "PRESET_CL_RL"
    assert "checkpoint_every" not in train and "stage2_episode" not in train
    assert int(run["seed"]) == 0 and run["params"]["episodes"] == "0"

    # A budget: --max-env-steps as given, --max-train-time as a duration in seconds.
    job = ctl_json(server, "train", "--preset", "cl-rl", "--track", "straight",
                   "--max-env-steps", "40", "--max-train-time", "2m")
    assert job["state"] == "JOB_STATE_SUCCEEDED", job
    train = ctl_json(server, "runs", "show", number(job["run"]))["spec"]["train"]
    assert int(train["max_env_steps"]) == 40 and train["max_train_time_s"] == 120
    assert int(job["train_result"]["env_steps"]) == 40

    # evaluate: --laps 1 --seed 0 as given, --centreline as a switch.
    job = ctl_json(server, "evaluate", "--classical", "--track", "straight", "--centreline",
                   "--laps", "1", "--seed", "0", "--detach")
    spec = job["spec"]["evaluate"]
    assert spec["classical"] is True and spec["centreline"] is True
    assert spec["laps"] == 1 and int(spec["seed"]) == 0
    r = ctl(server, "jobs", "cancel", job["name"])
    assert r.returncode in (0, 1), r.stderr  # 1: it had already ended.


def server_refusal(server, request):
    """CreateJob(request) straight through gRPC: the status message and the BadRequest
    (field, description) pairs of its details, for checking driftctl's printout against."""
    import grpc
    sys.path.insert(0, os.environ.get("DRIFTLAB_PY_STUBS", os.path.join(ROOT, "build", "python")))
    import driftlab_pb2 as pb
    import driftlab_pb2_grpc as rpc
    from google.rpc import error_details_pb2, status_pb2
    request = pb.CreateJobRequest(job=request(pb))
    with grpc.insecure_channel(server.target) as channel:
        try:
            rpc.JobServiceStub(channel).CreateJob(request, timeout=30)
        except grpc.RpcError as e:
            assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e
            details = dict(e.trailing_metadata())["grpc-status-details-bin"]
            status = status_pb2.Status.FromString(details)
            violations = []
            for any_detail in status.details:
                bad = error_details_pb2.BadRequest()
                if any_detail.Unpack(bad):
                    violations += [(v.field, v.description) for v in bad.field_violations]
            return e.details(), violations
    raise AssertionError("the server accepted " + str(request))


def test_bad_request_prints_each_field_violation(server):
    def bad_plan(pb):
        return pb.Job(spec=pb.JobSpec(plan=pb.PlanJobSpec(
            track=pb.TrackSource(track="tracks/straight"), ds_m=0, mu=0, boundary_margin_m=-1)))
    message, violations = server_refusal(server, bad_plan)
    assert violations and message.startswith("job.spec.plan.")
    r = ctl(server, "plan", "--track", "straight", "--ds", "0", "--mu", "0", "--margin", "-1")
    assert r.returncode == 1, r.stderr
    # The status, then one line per field violation, each as the server sent it.
    assert r.stderr.splitlines() == (["driftctl: invalid argument: " + message] +
                                     [f"  {field}: {text}" for field, text in violations])
    r = ctl(server, "plan", "--track", "straight", "--ds", "0")
    assert r.returncode == 1
    assert r.stderr.startswith("driftctl: invalid argument: job.spec.plan.ds_m"), r.stderr
    assert "\n  job.spec.plan.ds_m: " in r.stderr, r.stderr
    r = ctl(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes", "-1")
    assert r.returncode == 1
    assert "\n  job.spec.train.episodes: " in r.stderr, r.stderr


def test_detach_watch_and_cancel(server):
    r = ctl(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes", "100000",
            "--detach")
    assert r.returncode == 0, r.stderr
    job = r.stdout.strip()
    assert re.fullmatch(r"jobs/\d+", job), job
    r = ctl(server, "jobs", "cancel", number(job))
    assert r.returncode == 0, r.stderr
    # Watching a cancelled job: exit code 3.
    r = ctl(server, "jobs", "watch", job)
    assert r.returncode == 3
    assert "cancelled" in r.stdout and job + " cancelled" in r.stderr
    r = ctl(server, "jobs", "cancel", job)
    assert r.returncode == 1 and "failed precondition" in r.stderr, r.stderr
    r = ctl(server, "jobs", "list", "--kind", "train", "--state", "cancelled")
    assert r.returncode == 0 and job in r.stdout, r.stderr
    r = ctl(server, "runs", "list", "--kind", "train")
    assert r.returncode == 0 and "cl-rl" in r.stdout


def test_runs_show_and_compare(server):
    a = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--mu", "0.5")
    b = ctl_json(server, "plan", "--track", "straight", "--ds", "3")
    r = ctl(server, "runs", "show", number(a["run"]))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert re.search(r"^name +" + a["run"] + "$", out, re.M), out
    assert re.search(r"^kind +plan$", out, re.M) and re.search(r"^state +succeeded$", out, re.M)
    assert re.search(r"^job +" + a["name"] + "$", out, re.M), out
    assert re.search(r"^spec +plan track=tracks/straight ds_m=2 mu=0\.5$", out, re.M), out
    params = out.split("\nparams\n")[1].split("\nlatest metrics\n")[0]
    assert re.search(r"^  track +\S", params, re.M), out
    metrics = out.split("\nlatest metrics\n")[1]
    assert re.search(r"^  final_lap_time_s +\d", metrics, re.M), out
    assert ctl(server, "runs", "show", a["run"]).stdout == out
    r = ctl(server, "runs", "compare", number(a["run"]), b["run"])
    assert r.returncode == 0, r.stderr
    header = r.stdout.splitlines()[0].split()
    assert header == [a["run"], b["run"]]
    assert re.search(r"^metric final_lap_time_s", r.stdout, re.M)
    r = ctl(server, "runs", "show", "999999")
    assert r.returncode == 1 and "not found" in r.stderr


def test_local_times_and_enum_words(server):
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2")
    created = datetime.datetime.strptime(job["create_time"][:19], "%Y-%m-%dT%H:%M:%S")
    # TZ in the POSIX form needs no zone files: 5 h 30 min east of UTC.
    expect = (created + datetime.timedelta(hours=5, minutes=30)).strftime("%Y-%m-%dT%H:%M:%S")
    r = ctl(server, "jobs", "show", job["name"], env={"TZ": "IST-5:30"})
    assert r.returncode == 0, r.stderr
    assert re.search(r"^created +" + expect + r"\+05:30$", r.stdout, re.M), r.stdout
    assert re.search(r"^kind +plan$", r.stdout, re.M)
    assert re.search(r"^state +succeeded$", r.stdout, re.M)
    r = ctl(server, "jobs", "show", job["name"], env={"TZ": "UTC0"})
    assert re.search(r"^created +" + job["create_time"][:19] + r"\+00:00$", r.stdout, re.M)
    r = ctl(server, "laps", "show", job["plan_result"]["lap"])
    assert r.returncode == 0, r.stderr
    assert re.search(r" \d+\.\d{3} s goal ", r.stdout), r.stdout
    r = ctl(server, "jobs", "list", "--kind", "plan", "--state", "succeeded")
    assert r.returncode == 0 and " plan  succeeded " in r.stdout, r.stdout


SIM_STEPS = "0 0.7 0 0.7\n0.1 0.8 0 0.6\nreset\n0 0.7 0 0.7\n# a comment\n\n0.2 0.9 -0.1 0.7\n"


def sim_lines(server, *flags, stdin=SIM_STEPS):
    r = ctl(server, "sim", "--track", "straight", "--envs", "2", "--seed", "3", *flags,
            stdin=stdin)
    lines = [json.loads(l) for l in r.stdout.splitlines()]
    session = lines[0]
    for key in ("name", "create_time", "expire_time", "steps"):  # This session's own.
        session.pop(key, None)
    return r, lines


def test_sim_from_stdin(server):
    r, lines = sim_lines(server)
    assert r.returncode == 0, r.stderr
    assert len(lines[0]["observation_spec"]["low"]) == 38  # The session.
    assert lines[0]["num_envs"] == 2 and int(lines[0]["config"]["seed"]) == 3
    assert len(lines[1]["observations"]) == 2 * 38            # The reset.
    steps = [l for l in lines if "rewards" in l]
    assert len(steps) == 4 and all(len(s["rewards"]) == 2 for s in steps)
    r = ctl(server, "sim", "--track", "straight", stdin="zero one\n")
    assert r.returncode == 2


BAD_STEP = "0 0.7 0 0.7\n0 5 0 0.7\n0 0.7 0 0.7\n"


def test_sim_stream_and_unary_identical(server):
    stream, stream_lines = sim_lines(server)
    unary, unary_lines = sim_lines(server, "--unary")
    assert stream.returncode == 0 and unary.returncode == 0, stream.stderr + unary.stderr
    assert stream_lines == unary_lines
    # An error: in-band on the stream, the call's status in unary; exit code 1 after the lines
    # before it.
    stream, stream_lines = sim_lines(server, stdin=BAD_STEP)
    unary, unary_lines = sim_lines(server, "--unary", stdin=BAD_STEP)
    assert stream.returncode == 1 and unary.returncode == 1
    assert stream_lines == unary_lines and len(stream_lines) == 3  # Session, reset, one step.
    for r in (stream, unary):
        assert r.stderr.startswith("driftctl: invalid argument: "), r.stderr
        assert "actions[1]" in r.stderr.splitlines()[0] and "\n  " in r.stderr, r.stderr


def test_sim_stream_and_unary_errors_identical(server):
    stream, _ = sim_lines(server, stdin=BAD_STEP)
    unary, _ = sim_lines(server, "--unary", stdin=BAD_STEP)
    assert stream.stderr == unary.stderr


def test_exit_codes_on_errors(server):
    r = ctl(server, "plan", "--track", "atlantis")
    assert r.returncode == 1 and "atlantis" in r.stderr, r.stderr
    r = ctl(server, "plan")
    assert r.returncode == 2 and "--track is required" in r.stderr
    r = ctl(server, "plan", "--track", "senato", "--bogus", "1")
    assert r.returncode == 2 and "--bogus" in r.stderr
    r = ctl(server, "plan", "--track", "senato", "--ds", "two")
    assert r.returncode == 2 and "--ds" in r.stderr
    r = ctl(server, "train", "--preset", "best", "--track", "senato")
    assert r.returncode == 2 and "mlt-tgrl" in r.stderr
    r = ctl(server, "train", "--preset", "cl-rl", "--track", "senato", "--seed", "-1")
    assert r.returncode == 2 and "--seed" in r.stderr
    r = ctl(server, "frobnicate")
    assert r.returncode == 2
    r = ctl(server, "info", server_target="127.0.0.1:1")
    assert r.returncode == 4 and "unavailable" in r.stderr
    r = ctl(server, "jobs", "show", "99999")
    assert r.returncode == 1 and "not found" in r.stderr


def test_tracks_and_info(server):
    r = ctl(server, "tracks")
    assert r.returncode == 0 and "tracks/senato" in r.stdout
    info = ctl_json(server, "info")
    assert info["version"]
    r = ctl(server, "info")
    assert r.returncode == 0
    assert re.search(r"^started \d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d\d:\d\d$", r.stdout, re.M)


def test_surfaces_list_and_show(server):
    r = ctl(server, "surfaces")
    assert r.returncode == 0, r.stderr
    assert [line.split()[0] for line in r.stdout.splitlines()] == \
        ["surfaces/tarmac", "surfaces/gravel", "surfaces/snow"]
    listed = [json.loads(line) for line in ctl(server, "--json", "surfaces").stdout.splitlines()]
    gravel = listed[1]
    assert gravel["name"] == "surfaces/gravel"
    assert ctl_json(server, "surfaces", "show", "gravel") == gravel
    r = ctl(server, "surfaces", "show", "surfaces/gravel")
    assert r.returncode == 0, r.stderr
    assert re.search(r"^name +surfaces/gravel$", r.stdout, re.M), r.stdout
    assert re.search(r"^mu +" + re.escape(f"{gravel['mu']:g}") + "$", r.stdout, re.M), r.stdout
    assert re.search(r"^slip ratio +\[-[\d.]+, [\d.]+\]$", r.stdout, re.M), r.stdout
    assert ctl(server, "surfaces", "show").returncode == 2
    assert ctl(server, "surfaces", "show", "lava").returncode == 1


def test_plan_on_gravel_shows_its_surface(server):
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--surface", "gravel")
    assert job["state"] == "JOB_STATE_SUCCEEDED", job
    assert job["spec"]["plan"]["surface"] == "surfaces/gravel"
    plan, lap, run = job["plan_result"]["plan"], job["plan_result"]["lap"], job["run"]
    # The job's text names its run's surface; so do the run, the lap and the plan.
    r = ctl(server, "jobs", "show", job["name"])
    assert re.search(r"^surface +surfaces/gravel$", r.stdout, re.M), r.stdout
    r = ctl(server, "runs", "show", run)
    assert re.search(r"^surface +surfaces/gravel$", r.stdout, re.M), r.stdout
    assert ctl_json(server, "runs", "show", run)["surface"] == "surfaces/gravel"
    r = ctl(server, "laps", "show", lap)
    assert r.stdout.split()[:4] == [lap, run, "straight", "surfaces/gravel"], r.stdout
    r = ctl(server, "plans", "show", number(plan))
    assert r.returncode == 0, r.stderr
    assert re.search(r"^surface +surfaces/gravel$", r.stdout, re.M), r.stdout
    shown = ctl_json(server, "plans", "show", plan)
    assert shown["surface"] == shown["summary"]["surface"] == "surfaces/gravel"
    assert "nodes" not in shown or not shown["nodes"].get("values")
    # The lists show the surface in a column, and --surface filters.
    r = ctl(server, "runs", "list", "--kind", "plan")
    row = {line.split()[0]: line.split() for line in r.stdout.splitlines()}[run]
    assert row[row.index("plan") + 1] == "surfaces/gravel", r.stdout  # After the kind.
    for surface in ("gravel", "surfaces/gravel"):
        r = ctl(server, "laps", "list", "--surface", surface)
        assert r.returncode == 0, r.stderr
        assert lap in [line.split()[0] for line in r.stdout.splitlines()], r.stdout
        assert all(line.split()[3] == "surfaces/gravel" for line in r.stdout.splitlines())
        r = ctl(server, "plans", "list", "--track", "straight", "--surface", surface)
        assert [line.split()[0] for line in r.stdout.splitlines()][0] == plan, r.stdout
        assert all(line.split()[3] == "surfaces/gravel" for line in r.stdout.splitlines())
    r = ctl(server, "laps", "list", "--surface", "tarmac")
    assert r.returncode == 0 and lap not in r.stdout.split(), r.stdout
    r = ctl(server, "plans", "list", "--surface", "snow")
    assert r.returncode == 0 and plan not in r.stdout.split(), r.stdout


def test_surface_refusals_and_mismatch(server):
    r = ctl(server, "plan", "--track", "straight", "--surface", "lava")
    assert r.returncode == 1, r.stderr
    assert "\n  job.spec.plan.surface: " in r.stderr and "gravel" in r.stderr, r.stderr
    tarmac = ctl_json(server, "plan", "--track", "straight", "--ds", "2")["plan_result"]["plan"]
    # A tarmac plan as the reference of a session on gravel: refused, naming the field.
    r = ctl(server, "sim", "--track", "straight", "--surface", "gravel", "--plan-id", tarmac,
            stdin="0 0.7\n")
    assert r.returncode == 1 and r.stdout == "", r.stdout
    assert "\n  session.config.surface: " in r.stderr, r.stderr
    r = ctl(server, "sim", "--track", "straight", "--surface", "gravel", "--plan-id", tarmac,
            "--allow-surface-mismatch", stdin="0 0.7\n")
    assert r.returncode == 0, r.stderr
    session = json.loads(r.stdout.splitlines()[0])
    assert session["surface"] == "surfaces/gravel"
    assert session["config"]["allow_surface_mismatch"] is True
    r = ctl(server, "train", "--preset", "mlt-tgrl", "--track", "straight", "--episodes", "0",
            "--plan-id", tarmac, "--surface", "snow", "--detach")
    assert r.returncode == 1 and "\n  job.spec.train.surface: " in r.stderr, r.stderr
    job = ctl_json(server, "train", "--preset", "mlt-tgrl", "--track", "straight", "--episodes",
                   "0", "--plan-id", tarmac, "--surface", "snow", "--allow-surface-mismatch")
    assert job["state"] == "JOB_STATE_SUCCEEDED", job
    assert ctl_json(server, "runs", "show", job["run"])["surface"] == "surfaces/snow"
    r = ctl(server, "evaluate", "--classical", "--track", "straight", "--laps", "1",
            "--plan-id", tarmac, "--surface", "gravel", "--detach")
    assert r.returncode == 1 and "\n  job.spec.evaluate.surface: " in r.stderr, r.stderr
    r = ctl(server, "plan", "--track", "straight", "--allow-surface-mismatch")
    assert r.returncode == 2 and "--allow-surface-mismatch" in r.stderr, r.stderr


def test_help_after_a_command_and_misspelt_flags(server):
    """`train --help` prints the usage (exit 0), not "--help needs a value"; a misspelt required
    flag is named as unknown with the flag it resembles, not reported as a missing one."""
    r = ctl(server, "train", "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: driftctl") and "train --preset P" in r.stdout
    r = ctl(server, "plan", "--trak", "senato")
    assert r.returncode == 2
    assert "unknown option --trak (did you mean --track?)" in r.stderr
    r = ctl(server, "plan", "--ds", "2")
    assert r.returncode == 2 and "--track is required" in r.stderr


def test_runs_metrics_prints_a_metric_history(server):
    job = ctl_json(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes", "4")
    run = number(job["run"])
    r = ctl(server, "runs", "metrics", run, "episode_return", "--csv")
    assert r.returncode == 0, r.stderr
    rows = r.stdout.splitlines()
    assert rows[0] == "step,wall_time_s,episode_return"
    assert [int(row.split(",")[0]) for row in rows[1:]] == [0, 1, 2, 3]
    assert all(float(row.split(",")[2]) < 0 for row in rows[1:])  # Crashes on a short budget.
    r = ctl(server, "runs", "metrics", run, "episode_return", "--max-points", "2")
    assert r.returncode == 0, r.stderr
    assert "(2 bucket means of 4 points; --max-points 0 for all)" in r.stdout
    history = ctl_json(server, "runs", "metrics", run, "episode_return")
    assert history["total_points"] == "4" and len(history["values"]) == 4
    # A misspelt key names the keys the run has.
    r = ctl(server, "runs", "metrics", run, "episode_retrun")
    assert r.returncode == 1 and "has no metric 'episode_retrun'" in r.stderr
    assert "episode_return" in r.stderr


def test_plans_export_writes_a_plan_csv_that_driftlabd_reads(server, tmp_path):
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--surface", "gravel")
    plan = job["plan_result"]["plan"]
    out = tmp_path / "plan.csv"
    r = ctl(server, "plans", "export", number(plan), "--out", str(out))
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0].startswith("# driftlab plan: track straight, open, lap time ")
    assert '"surface":"gravel"' in lines[1] and '"plan":"' + plan + '"' in lines[1]
    assert lines[2] == ("# s_m,x_m,y_m,yaw_rad,speed_mps,sideslip_rad,yaw_rate_radps,offset_m,"
                        "heading_error_rad,steer_rad,slip_ratio,time_s")
    assert all(len(line.split(",")) == 12 for line in lines[3:]) and len(lines) > 10
    # The one-shot commands take it as a plan of its surface, and refuse it on another.
    driftlabd = os.path.join(BIN_DIR, "driftlabd")
    ok = subprocess.run([driftlabd, "evaluate", "--classical", "--track", "straight", "--plan",
                         str(out), "--surface", "gravel", "--laps", "1", "--json"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    refused = subprocess.run([driftlabd, "evaluate", "--classical", "--track", "straight",
                              "--plan", str(out), "--laps", "1"], capture_output=True, text=True,
                             timeout=120)
    assert refused.returncode == 1 and "planned on gravel" in refused.stderr, refused.stderr


def test_local_jobs_say_where_they_run_and_resources_reach_the_server(server):
    """On the local executor: `info` names it, a job runs "local on HOST" (`jobs show`) and
    "local" (`jobs list`, the column after the principal); --cpus, --memory-mib and --time-limit
    reach the spec as given, and the server checks their ranges."""
    r = ctl(server, "info")
    assert r.returncode == 0 and re.search(r"^executor local$", r.stdout, re.M), r.stdout
    job = ctl_json(server, "plan", "--track", "straight", "--ds", "2", "--cpus", "2",
                   "--memory-mib", "512", "--time-limit", "2h")
    assert job["state"] == "JOB_STATE_SUCCEEDED", job
    assert job["spec"]["resources"] == {"cpus": 2, "memory_mib": "512", "time_limit_s": "7200"}
    assert job["execution"]["executor"] == "local"
    assert job["execution"]["node"] == socket.gethostname()
    r = ctl(server, "jobs", "show", number(job["name"]))
    assert re.search(r"^executor +local on " + re.escape(socket.gethostname()) + "$", r.stdout,
                     re.M), r.stdout
    r = ctl(server, "jobs", "list", "--kind", "plan")
    rows = {line.split("  ")[0]: line.split("  ") for line in r.stdout.splitlines()}
    assert rows[job["name"]][6:8] == ["anonymous", "local"], r.stdout
    r = ctl(server, "plan", "--track", "straight", "--cpus", "0")
    assert r.returncode == 1 and "\n  job.spec.resources.cpus: " in r.stderr, r.stderr


def test_train_resume_continues_the_run(server):
    """`train --resume RUN` without --preset or --track: the run goes on from its checkpoint to
    the new --episodes total, in the same run."""
    first = ctl_json(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes",
                     "2", "--checkpoint-every", "1")
    assert first["state"] == "JOB_STATE_SUCCEEDED", first
    resumed = ctl_json(server, "train", "--resume", number(first["run"]), "--episodes", "4")
    assert resumed["state"] == "JOB_STATE_SUCCEEDED", resumed
    train = resumed["spec"]["train"]
    assert train["resume_run"] == first["run"] and train["preset"] == "PRESET_UNSPECIFIED"
    assert "track" not in train
    assert resumed["run"] == first["run"]
    assert resumed["train_result"]["episodes_done"] == 4
    assert resumed["train_result"]["checkpoint_episode"] == 4
    r = ctl(server, "train", "--resume", "999999", "--detach")
    assert r.returncode == 1 and "runs/999999" in r.stderr, r.stderr
