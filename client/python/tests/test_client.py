"""The client API against a real server."""
import datetime
import socket

import grpc
import numpy as np
import pytest

import driftlab
from driftlab import InvalidArgument, NotFound, job_state_name
from driftlab._stubs import pb

UTC = datetime.timezone.utc


def test_plan_job_results_as_numpy(client, senato_plan):
    job = senato_plan
    assert (job.kind, job.state, job_state_name(job.state)) == ("plan", "succeeded", "succeeded")
    assert job.plan.startswith("plans/") and job.lap.startswith("laps/")
    plan = client.get_plan(job)  # The job's plan; as client.get_plan(job.plan).
    assert plan.name == job.plan and plan.track == "senato" and plan.converged
    assert plan.summary.ds_m == 2.0 and plan.summary.boundary_margin_m == 0.5
    assert isinstance(plan.nodes["speed_mps"], np.ndarray)
    assert plan.nodes["speed_mps"].dtype == np.float64
    n = len(plan.nodes["s_m"])
    assert n > 100 and all(len(v) == n for v in plan.nodes.values())
    assert "offset_m" in plan.nodes and "lateral_m" not in plan.nodes
    # Independent check of the stored nodes: the time column is the CG path length over speed.
    x, y, v, t = (plan.nodes[k] for k in ("x_m", "y_m", "speed_mps", "time_s"))
    dt = np.hypot(np.diff(x), np.diff(y)) / (0.5 * (v[1:] + v[:-1]))
    assert np.allclose(np.cumsum(dt), t[1:] - t[0], rtol=0.01)
    laps = client.list_laps(track="senato", method="mlt-plan")
    assert [lap.name for lap in laps] == job.laps == [job.lap]
    lap = client.get_lap(job)
    assert lap.lap_time_s == pytest.approx(plan.lap_time_s)
    assert lap.end_reason == "goal" and lap.completed
    assert lap.statistics.laps == 1 and lap.speed_max_mps == lap.statistics.speed_max_mps > 0
    assert {"x_m", "y_m", "speed_mps", "sideslip_rad", "offset_m"} <= set(lap.trace)
    listed = client.list_plans(track="senato")
    assert [p.name for p in listed] == [plan.name] and listed[0].nodes == {}


def test_timestamps_are_aware_utc_datetimes(client, senato_plan):
    job = senato_plan
    now = datetime.datetime.now(UTC)
    for t in (job.create_time, job.start_time, job.end_time):
        assert isinstance(t, datetime.datetime) and t.tzinfo is not None
        assert t.utcoffset() == datetime.timedelta(0)
        assert now - datetime.timedelta(minutes=30) < t <= now + datetime.timedelta(seconds=5)
    assert job.create_time <= job.start_time <= job.end_time
    run = client.get_run(job)
    assert run.name == job.run and run.job == job.name
    assert run.create_time.tzinfo is not None and run.end_time >= run.start_time
    assert client.server_info().start_time <= job.create_time
    assert client.get_plan(job).create_time.tzinfo is not None


def test_bare_names_and_resource_names_are_the_same(client, senato_plan):
    job = senato_plan
    for ref in (job.id, str(job.id), job.name, job):
        assert client.get_job(ref).name == job.name
    assert client.get_plan(job.plan.split("/")[1]).name == job.plan
    assert client.get_run(int(job.run.split("/")[1])).name == job.run
    assert client.get_track("senato").name == "tracks/senato"
    assert client.get_track("tracks/senato").length_m > 100
    with pytest.raises(NotFound):
        client.get_job(424242)


def test_unset_options_take_defaults_and_zero_is_sent_as_zero(client):
    zero = client.submit_plan(track="straight", ds_m=2.0, boundary_margin_m=0.0,
                              request_id="py-zero-margin")
    default = client.submit_plan(track="straight", ds_m=2.0, request_id="py-default-margin")
    # The spec as the server received it: an unset optional field reads None, a set zero 0.
    assert zero.message.spec.plan.HasField("boundary_margin_m")
    assert zero.spec.plan.boundary_margin_m == 0.0
    assert not default.message.spec.plan.HasField("boundary_margin_m")
    assert default.spec.plan.boundary_margin_m is None and default.spec.plan.mu is None
    assert default.spec.plan.ds_m == 2.0 and default.spec.plan.threads is None
    zero, default = client.wait(zero, timeout_s=60), client.wait(default, timeout_s=60)
    assert client.get_plan(zero).summary.boundary_margin_m == 0.0
    assert client.get_plan(default).summary.boundary_margin_m == pytest.approx(0.05)
    # A train job of zero episodes with seed 0: both zeros reach the run.
    train = client.submit_train("cl-rl", "straight", episodes=0, seed=0)
    assert train.spec.train.seed == 0 and train.spec.train.episodes == 0
    train = client.wait(train, timeout_s=120)
    assert train.train_result is None or train.train_result.episodes_done == 0
    run = client.get_run(train)
    assert run.seed == 0 and run.params["seed"] == "0" and run.params["episodes"] == "0"
    assert run.spec.train.seed == 0 and run.spec.train.checkpoint_every is None
    seeded = client.submit_train("cl-rl", "straight", episodes=0)
    assert seeded.spec.train.seed is None and seeded.spec.train.stage2_episode is None
    assert client.get_run(client.wait(seeded, timeout_s=120)).seed == 1


def test_bad_requests_name_each_field(client):
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track="senato", ds_m=50.0)
    err = e.value
    assert err.code == grpc.StatusCode.INVALID_ARGUMENT
    assert err.violations and err.violations[0].field == "job.spec.plan.ds_m"
    assert "50" in err.violations[0].description and "50" in err.message
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track=("mine", "x_m,y_m\n1,2\nbad\n"))
    assert e.value.fields[0].startswith("job.spec.plan.track.csv")
    with pytest.raises(NotFound) as e:
        client.submit_plan(track="atlantis")
    assert "atlantis" in e.value.message
    with pytest.raises(InvalidArgument) as e:  # Refused by the client, in the server's form.
        client.submit_train(preset="nonsense", track="senato")
    assert e.value.fields == ["job.spec.train.preset"]
    # A raw bare name, without the client's prefixing, is refused by the server.
    with pytest.raises(grpc.RpcError) as raw:
        client.job_service.GetJob(pb.GetJobRequest(name="3"), timeout=10)
    assert raw.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert driftlab.errors.from_rpc_error(raw.value).fields == ["name"]


def test_server_keeps_the_contract_details(client, senato_plan):
    """What the contract promises beyond the proto (api-contract.md)."""
    # GetJob returns the spec (ListJobs and WatchJob do not).
    assert client.get_job(senato_plan).spec.plan.track.track == "tracks/senato"
    # start_time and end_time are unset until the job runs and ends (not the epoch).
    queued = client.submit_train("cl-rl", "straight", episodes=100000)
    assert not queued.message.HasField("end_time")
    assert queued.state != "queued" or not queued.message.HasField("start_time")
    client.cancel(queued)
    # The status message is "<field>: <description>" of the first violation, and the
    # description does not repeat the field.
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track="senato", ds_m=50.0)
    field, description = e.value.violations[0]
    assert e.value.message == f"{field}: {description}"
    assert not description.startswith(field)


def test_resources_reach_the_server_and_local_jobs_say_where_they_run(client, senato_plan):
    assert client.server_info().executor == "local"
    where = senato_plan.execution
    assert where.executor == "local" and where.node == socket.gethostname()
    assert where.slurm_job_id == "" and where.last_heartbeat_time is None
    job = client.submit_plan("straight", ds_m=2.0, cpus=2, time_limit_s=datetime.timedelta(hours=2))
    assert job.spec.resources.cpus == 2 and job.spec.resources.time_limit_s == 7200
    assert job.spec.resources.memory_mib is None
    client.wait(job, timeout_s=60)
    with pytest.raises(InvalidArgument) as e:  # The server checks the range; the client sends 0.
        client.submit_plan("straight", resources={"memory_mib": 0})
    assert e.value.fields == ["job.spec.resources.memory_mib"]


def test_nmpc_evaluate_job(client):
    # The job plans the straight for tracking, then the NMPC drives it (docs/nmpc.md).
    job = client.wait(client.submit_evaluate("straight", nmpc=True, laps=1), timeout_s=120)
    assert job.state == "succeeded", job
    lap = client.get_lap(job.evaluate_result.laps[0])
    assert lap.method == "nmpc" and lap.completed
    with pytest.raises(ValueError):
        client.submit_evaluate("straight", nmpc=True, classical=True)


def test_evaluate_drives_the_best_or_the_latest_policy(client):
    # Ten circuit episodes: one evaluation, whose policy the run keeps as its best.
    train = client.wait(client.submit_train("cl-rl", "straight", episodes=10), timeout_s=120)
    assert train.state == "succeeded", train
    for which, kept in ((None, "best"), ("best", "best"), ("latest", "final")):
        job = client.wait(client.submit_evaluate("straight", policy_run=train, laps=1,
                                                 centreline=True, policy_checkpoint=which),
                          timeout_s=120)
        assert job.state == "succeeded", job
        assert client.get_run(job).params["policy_checkpoint"] == kept
    with pytest.raises(ValueError):
        client.submit_evaluate("straight", policy_run=train, policy_checkpoint="newest")


def test_idempotent_submit_and_listing(client):
    a = client.submit_plan(track="straight", ds_m=2.0, request_id="py-straight", experiment="py")
    b = client.submit_plan(track="straight", ds_m=2.0, request_id="py-straight", experiment="py")
    assert a.name == b.name and a.experiment == "experiments/py"
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track="straight", ds_m=4.0, request_id="py-straight")
    assert "request_id" in str(e.value)
    client.wait(a, timeout_s=60)
    assert a.name in [j.name for j in client.list_jobs(kind="plan", experiment="py")]
    assert a.name not in [j.name for j in client.list_jobs(kind="train", experiment="py")]
    assert a.name in [j.name for j in client.list_jobs(state="succeeded")]
    assert [j.spec for j in client.list_jobs(experiment="py")] == [None]  # Without spec.
    exp = [x for x in client.list_experiments() if x.name == "experiments/py"]
    assert exp and exp[0].run_count == 1 and exp[0].create_time.tzinfo is not None
    run = client.get_run(a.run)
    assert run.params["track"] == "straight" and run.kind == "plan" and run.state == "succeeded"
    assert run.name in [r.name for r in client.list_runs(experiment="py", kind="plan")]


def test_lists_iterate_over_every_page(client):
    names = [client.submit_plan(track="straight", ds_m=4.0, request_id=f"py-page-{i}",
                                experiment="py-paging").name for i in range(5)]
    for job in names:
        client.wait(job, timeout_s=60)
    every = [j.name for j in client.list_jobs(experiment="py-paging")]
    assert every == names[::-1]  # Newest first.
    calls = []
    real = client.call

    def counting(method, request, timeout_s=None):
        calls.append(request.page_token)
        return real(method, request, timeout_s)

    client.call = counting
    try:
        assert [j.name for j in client.list_jobs(experiment="py-paging", page_size=2)] == every
        assert len(calls) == 3 and calls[0] == "" and all(calls[1:])  # 2 + 2 + 1.
        calls.clear()
        assert [j.name for j in client.list_jobs(experiment="py-paging", page_size=2,
                                                 limit=3)] == every[:3]
        assert len(calls) == 2
        calls.clear()
        runs = client.list_runs(experiment="py-paging", page_size=1)
        assert len(runs) == 5 and len(calls) in (5, 6)  # The last page may say so late.
        laps = client.list_laps(track="straight", method="mlt-plan", page_size=2)
        assert len(laps) >= 5 and len({lap.name for lap in laps}) == len(laps)
        assert [lap.name for lap in laps] == \
            [lap.name for lap in client.list_laps(track="straight", method="mlt-plan")]
    finally:
        del client.call
    # A token is bound to its filter.
    first = client.job_service.ListJobs(
        pb.ListJobsRequest(experiment="experiments/py-paging", page_size=2), timeout=10)
    with pytest.raises(grpc.RpcError) as e:
        client.job_service.ListJobs(pb.ListJobsRequest(page_size=2,
                                                       page_token=first.next_page_token),
                                    timeout=10)
    assert driftlab.errors.from_rpc_error(e.value).fields == ["page_token"]


def test_watch_is_resumable_and_metrics_are_arrays(client, senato_plan):
    events = list(client.watch(senato_plan))
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    assert events[-1].job is not None and events[-1].job.state == "succeeded"
    assert events[-1].job.spec is None
    assert any(e.metrics for e in events)
    assert all(isinstance(m.key, str) for e in events for m in e.metrics)
    tail = list(client.watch(senato_plan.name, after_sequence=len(events) - 3))
    assert [e.sequence for e in tail] == [len(events) - 2, len(events) - 1, len(events)]
    steps, values = client.metric_history(senato_plan, "lap_time_s")
    assert steps.dtype == np.int64 and values.dtype == np.float64 and len(steps) > 0
    s2, v2 = client.metric_history(senato_plan.run, "lap_time_s", max_points=2)
    assert len(v2) == min(2, len(values))
    _, final = client.metric_history(senato_plan, "final_lap_time_s")
    assert final[-1] == pytest.approx(senato_plan.plan_result.lap_time_s)


def test_train_streams_then_cancel(client):
    job = client.submit_train(preset="cl-rl", track="straight", episodes=100000)
    assert job.kind == "train" and job.state in ("queued", "running")
    seen = 0
    for ev in client.watch(job):
        seen += sum(m.key == "episode_return" for m in ev.metrics)
        if seen >= 3:
            break
    client.cancel(job.id)
    with pytest.raises(driftlab.JobFailed) as e:
        client.wait(job, timeout_s=60)
    assert e.value.job.state == "cancelled"
    assert e.value.code == grpc.StatusCode.CANCELLED
    steps, values = client.metric_history(job, "episode_return")
    assert len(values) >= seen
    assert client.get_run(job).state == "cancelled"


def test_tracks_sessions_health_and_reflection(server, client):
    tracks = client.list_tracks()
    names = [t.name for t in tracks]
    assert "tracks/senato" in names and "tracks/straight" in names
    assert [t.name for t in client.list_tracks(page_size=1)] == names
    assert len(client.list_tracks(limit=1)) == 1
    info = client.server_info()
    assert info.version and info.start_time.tzinfo is not None
    env = driftlab.RemoteEnv(client, track="straight")
    env.reset(seed=1)
    env.step([0.0, 0.7])
    session = client.get_session(env.session_name.split("/")[1])
    assert session.name == env.session_name and session.steps == 1 and session.num_envs == 1
    assert session.expire_time > session.create_time
    assert env.session_name in [s.name for s in client.list_sessions()]
    env.close()
    assert env.session_name not in [s.name for s in client.list_sessions()]
    # Standard health service: HealthCheckResponse{status: SERVING} is b"\x08\x01".
    check = client.channel.unary_unary("/grpc.health.v1.Health/Check")
    assert check(b"", timeout=5) == b"\x08\x01"
    # Server reflection lists the services: ServerReflectionRequest{list_services: ""}.
    reflect = client.channel.stream_stream(
        "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo")
    reply = b"".join(reflect(iter([b"\x3a\x00"]), timeout=5))
    for service in (b"JobService", b"RunService", b"PlanService", b"LapService",
                    b"SessionService", b"TrackService", b"SurfaceService", b"InfoService"):
        assert b"driftlab.v1." + service in reply
