"""Job resources, resumed training and where a job runs, from the clients' side: the requests the
Python client and driftctl build (JobSpec.resources, TrainJobSpec.resume_run) and how they show
Job.execution and ServerInfo.executor. Against a stand-in of the server's gRPC services in this
process (a constructed Job per case, each CreateJob request kept), so that Slurm's states can be
shown without a cluster; no driftlabd needed."""
import datetime
import os
import re
import subprocess
import threading
import time
from concurrent import futures

import grpc
import pytest
from google.protobuf.timestamp_pb2 import Timestamp

from conftest import BIN_DIR

from driftlab import Client
from driftlab._stubs import pb, rpc
from driftlab.client import job_resources

DRIFTCTL = os.path.join(BIN_DIR, "driftctl")
HEARTBEAT_AGE_S = 3


def slurm_job(number, state, execution, **fields):
    return pb.Job(name=f"jobs/{number}", kind=pb.JOB_KIND_TRAIN, state=state,
                  experiment="experiments/default", run=f"runs/{number}", principal="alice",
                  execution=execution, **fields)


def constructed_jobs():
    """The jobs the stand-in holds, by number: a running Slurm job with a heartbeat, a pending
    one on its second attempt, a local one, one without an execution (an older server), one not
    yet submitted to Slurm, and one with a long pending reason."""
    beat = Timestamp(seconds=int(time.time()) - HEARTBEAT_AGE_S)
    running = pb.Execution(executor="slurm", slurm_job_id="1234", slurm_state="RUNNING",
                           slurm_reason="None", node="node1", attempt=1,
                           last_heartbeat_time=beat)
    pending = pb.Execution(executor="slurm", slurm_job_id="1235", slurm_state="PENDING",
                           slurm_reason="Priority", attempt=2)
    return {
        7: slurm_job(7, pb.JOB_STATE_RUNNING, running, progress=0.25,
                     progress_text="episode 75/300"),
        8: slurm_job(8, pb.JOB_STATE_QUEUED, pending),
        9: slurm_job(9, pb.JOB_STATE_SUCCEEDED, pb.Execution(executor="local", node="host-a"),
                     progress=1.0),
        10: slurm_job(10, pb.JOB_STATE_SUCCEEDED, pb.Execution(), progress=1.0),
        11: slurm_job(11, pb.JOB_STATE_QUEUED, pb.Execution(executor="slurm")),
    }


class StandIn(rpc.JobServiceServicer, rpc.InfoServiceServicer):
    """JobService (CreateJob keeps each request; GetJob, ListJobs and WatchJob answer with the
    constructed jobs) and InfoService (executor "slurm")."""

    def __init__(self):
        self.jobs = constructed_jobs()
        self.requests = []
        self.lock = threading.Lock()

    def CreateJob(self, request, context):
        with self.lock:
            self.requests.append(request)
        job = pb.Job()
        job.CopyFrom(request.job)
        job.name, job.state, job.run = "jobs/100", pb.JOB_STATE_QUEUED, "runs/100"
        job.execution.CopyFrom(pb.Execution(executor="slurm"))
        return job

    def GetJob(self, request, context):
        number = int(request.name.split("/")[1])
        if number not in self.jobs:
            context.abort(grpc.StatusCode.NOT_FOUND, f"{request.name} not found")
        return self.jobs[number]

    def ListJobs(self, request, context):
        return pb.ListJobsResponse(jobs=[self.jobs[n] for n in sorted(self.jobs, reverse=True)])

    def WatchJob(self, request, context):
        # jobs/7's life as events: pending (twice, the second without a change of its batch
        # job), then running on node1; then the stream ends.
        base = self.jobs[7]
        for seq, state, slurm_state, node in ((1, pb.JOB_STATE_QUEUED, "PENDING", ""),
                                              (2, pb.JOB_STATE_QUEUED, "PENDING", ""),
                                              (3, pb.JOB_STATE_RUNNING, "RUNNING", "node1")):
            job = pb.Job(name=base.name, state=state, kind=base.kind)
            job.execution.CopyFrom(pb.Execution(
                executor="slurm", slurm_job_id="1234", slurm_state=slurm_state, node=node,
                slurm_reason="Priority" if slurm_state == "PENDING" else "None"))
            yield pb.JobEvent(sequence=seq, job=job)

    def GetServerInfo(self, request, context):
        return pb.ServerInfo(version="0.0-standin", executor="slurm", workers=2)


@pytest.fixture(scope="module")
def standin():
    s = StandIn()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    rpc.add_JobServiceServicer_to_server(s, server)
    rpc.add_InfoServiceServicer_to_server(s, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    s.target = f"127.0.0.1:{port}"
    yield s
    server.stop(grace=None)


def last_request(standin):
    with standin.lock:
        return standin.requests[-1]


def ctl(standin, *args):
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLAB_")}
    return subprocess.run([DRIFTCTL, "--server", standin.target, *args], capture_output=True,
                          text=True, env=env, timeout=60)


# ----- the Python client ----------------------------------------------------------------------

def test_python_submit_sends_resources_as_given(standin):
    with Client(standin.target) as client:
        # A zero is sent (the server checks the ranges), an unset field is left unset.
        client.submit_plan("straight", resources={"cpus": 0, "memory_mib": 4096})
        r = last_request(standin).job.spec.resources
        assert r.HasField("cpus") and r.cpus == 0 and r.memory_mib == 4096
        assert not r.HasField("time_limit_s")
        client.submit_evaluate("straight", classical=True, cpus=2,
                               time_limit_s=datetime.timedelta(hours=2))
        spec = last_request(standin).job.spec
        assert spec.resources == pb.Resources(cpus=2, time_limit_s=7200)
        assert spec.evaluate.classical
        client.submit_plan("straight", resources=pb.Resources(time_limit_s=60), memory_mib=64)
        assert last_request(standin).job.spec.resources == pb.Resources(time_limit_s=60,
                                                                        memory_mib=64)
        # Without resources the spec has none.
        client.submit_plan("straight")
        assert not last_request(standin).job.spec.HasField("resources")


def test_python_resources_refuse_unknown_and_repeated_keys():
    with pytest.raises(TypeError, match="unknown key.*gpus.*cpus, memory_mib, time_limit_s"):
        job_resources({"gpus": 1})
    with pytest.raises(TypeError, match="cpus given both"):
        job_resources({"cpus": 1}, cpus=2)
    assert job_resources(None) is None and job_resources({}, cpus=None) is None


def test_python_resume_run_leaves_preset_and_track_unset(standin):
    with Client(standin.target) as client:
        job = client.submit_train(resume_run=3, episodes=600, time_limit_s=5400)
        spec = last_request(standin).job.spec
        assert spec.train.resume_run == "runs/3" and spec.train.episodes == 600
        assert spec.train.preset == pb.PRESET_UNSPECIFIED
        assert not spec.train.HasField("track") and not spec.train.HasField("seed")
        assert spec.resources == pb.Resources(time_limit_s=5400)
        assert job.execution.executor == "slurm"
        # A train Job names its run; preset and track may still be given.
        client.submit_train("cl-rl", "straight", resume_run=client.get_job(7))
        train = last_request(standin).job.spec.train
        assert train.resume_run == "runs/7" and train.preset == pb.PRESET_CL_RL
        assert train.track.track == "tracks/straight"


def test_python_train_budget_is_sent_as_given(standin):
    with Client(standin.target) as client:
        client.submit_train("mlt-tgrl-no-aas", "straight", max_env_steps=5000)
        train = last_request(standin).job.spec.train
        assert train.preset == pb.PRESET_MLT_TGRL_NO_AAS and train.max_env_steps == 5000
        assert not train.HasField("max_train_time_s") and not train.HasField("episodes")
        client.submit_train(resume_run=3, max_train_time_s=90.5)
        train = last_request(standin).job.spec.train
        assert train.max_train_time_s == 90.5 and not train.HasField("max_env_steps")


def test_python_job_execution_and_server_executor(standin):
    with Client(standin.target) as client:
        running = client.get_job(7).execution
        assert (running.executor, running.slurm_job_id, running.slurm_state, running.node,
                running.attempt) == ("slurm", "1234", "RUNNING", "node1", 1)
        age = datetime.datetime.now(datetime.timezone.utc) - running.last_heartbeat_time
        assert datetime.timedelta(seconds=HEARTBEAT_AGE_S - 1) < age < datetime.timedelta(
            seconds=HEARTBEAT_AGE_S + 30)
        pending = client.get_job(8).execution
        assert pending.slurm_reason == "Priority" and pending.last_heartbeat_time is None
        assert client.get_job(10).execution.executor == ""
        assert client.server_info().executor == "slurm"


# ----- driftctl -------------------------------------------------------------------------------

def test_driftctl_resource_flags_set_the_request(standin):
    r = ctl(standin, "plan", "--track", "straight", "--cpus", "0", "--memory-mib", "4096",
            "--time-limit", "90m", "--detach")
    assert r.returncode == 0 and r.stdout == "jobs/100\n", r.stderr
    res = last_request(standin).job.spec.resources
    assert res.HasField("cpus") and res.cpus == 0  # An explicit zero is sent, not dropped.
    assert res.memory_mib == 4096 and res.time_limit_s == 5400
    for typed, seconds in (("7200", 7200), ("2h", 7200), ("1h30m", 5400), ("1d", 86400),
                           ("45s", 45), ("0", 0), ("-5", -5), ("1d2h3m4s", 93784)):
        r = ctl(standin, "evaluate", "--classical", "--track", "straight", "--time-limit", typed,
                "--detach")
        assert r.returncode == 0, (typed, r.stderr)
        res = last_request(standin).job.spec.resources
        assert res.HasField("time_limit_s") and res.time_limit_s == seconds, typed
        assert not res.HasField("cpus") and not res.HasField("memory_mib")
    r = ctl(standin, "plan", "--track", "straight", "--detach")
    assert r.returncode == 0 and not last_request(standin).job.spec.HasField("resources")


@pytest.mark.parametrize("flag,value", [("time-limit", "90x"), ("time-limit", "1h30"),
                                        ("time-limit", "30m1h"), ("time-limit", "h"),
                                        ("time-limit", ""), ("cpus", "two"),
                                        ("cpus", "99999999999"), ("memory-mib", "1.5")])
def test_driftctl_bad_resource_flags_name_the_flag(standin, flag, value):
    before = len(standin.requests)
    r = ctl(standin, "train", "--preset", "cl-rl", "--track", "straight", f"--{flag}", value)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith(f"driftctl train: --{flag} "), r.stderr
    assert len(standin.requests) == before  # Nothing was sent.


def test_driftctl_train_resume(standin):
    r = ctl(standin, "--json", "train", "--resume", "3", "--episodes", "600", "--detach")
    assert r.returncode == 0, r.stderr
    train = last_request(standin).job.spec.train
    assert train.resume_run == "runs/3" and train.episodes == 600
    assert train.preset == pb.PRESET_UNSPECIFIED and not train.HasField("track")
    assert not train.surface and not train.reference_plan
    r = ctl(standin, "train", "--resume", "runs/3", "--preset", "cl-rl", "--track", "straight",
            "--detach")
    assert r.returncode == 0, r.stderr
    train = last_request(standin).job.spec.train
    assert train.resume_run == "runs/3" and train.preset == pb.PRESET_CL_RL
    assert train.track.track == "tracks/straight"
    # Without --resume, --preset and --track stay required.
    r = ctl(standin, "train", "--track", "straight")
    assert r.returncode == 2 and "--preset is required" in r.stderr, r.stderr
    r = ctl(standin, "train", "--preset", "cl-rl")
    assert r.returncode == 2 and "--track is required" in r.stderr, r.stderr
    r = ctl(standin, "train", "--help")
    assert r.returncode == 0 and "train --resume RUN" in r.stdout
    assert "--cpus N" in r.stdout and "--time-limit T" in r.stdout


def test_driftctl_jobs_show_says_where_a_job_runs(standin):
    r = ctl(standin, "jobs", "show", "7")
    assert r.returncode == 0, r.stderr
    m = re.search(r"^executor +slurm, batch job 1234 \(RUNNING\) on node1, attempt 1, "
                  r"last heartbeat (\d+) s ago$", r.stdout, re.M)
    assert m, r.stdout
    assert HEARTBEAT_AGE_S <= int(m.group(1)) < HEARTBEAT_AGE_S + 30
    r = ctl(standin, "jobs", "show", "jobs/8")
    assert re.search(r"^executor +slurm, batch job 1235 \(PENDING: Priority\), attempt 2$",
                     r.stdout, re.M), r.stdout
    r = ctl(standin, "jobs", "show", "9")
    assert re.search(r"^executor +local on host-a$", r.stdout, re.M), r.stdout
    r = ctl(standin, "jobs", "show", "11")
    assert re.search(r"^executor +slurm, not submitted yet$", r.stdout, re.M), r.stdout
    # A server that says nothing: no executor line.
    r = ctl(standin, "jobs", "show", "10")
    assert r.returncode == 0 and "executor" not in r.stdout, r.stdout


def test_driftctl_jobs_list_has_an_executor_column(standin):
    r = ctl(standin, "jobs", "list")
    assert r.returncode == 0, r.stderr
    # name, kind, state, progress, created, run, principal, executor, then result and progress.
    rows = {line.split("  ")[0]: line.split("  ") for line in r.stdout.splitlines()}
    assert list(rows) == [f"jobs/{n}" for n in (11, 10, 9, 8, 7)], r.stdout
    assert [rows[f"jobs/{n}"][7] for n in (7, 8, 9, 10, 11)] == [
        "slurm:1234 RUNNING node1", "slurm:1235 PENDING (Priority)", "local", "-", "slurm"]
    assert rows["jobs/7"][:3] == ["jobs/7", "train", "running"] and rows["jobs/7"][6] == "alice"
    assert rows["jobs/7"][8] == "episode 75/300"


def test_driftctl_jobs_watch_prints_slurm_state_changes(standin):
    r = ctl(standin, "jobs", "watch", "7")
    assert r.returncode == 3, r.stderr  # jobs/7 is still running when the stream ends.
    assert r.stdout.splitlines() == ["#1 executor slurm:1234 PENDING (Priority)", "#1 queued 0% ",
                                     "#2 queued 0% ", "#3 executor slurm:1234 RUNNING node1",
                                     "#3 running 0% "], r.stdout


def test_driftctl_info_prints_the_executor(standin):
    r = ctl(standin, "info")
    assert r.returncode == 0, r.stderr
    assert re.search(r"^executor slurm$", r.stdout, re.M), r.stdout
