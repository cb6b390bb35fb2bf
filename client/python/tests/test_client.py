"""The client API against a real server."""
import grpc
import numpy as np
import pytest

import driftlab
from driftlab import Client, InvalidArgument, NotFound, job_state_name


def test_plan_job_results_as_numpy(client, senato_plan):
    job = senato_plan
    assert job_state_name(job.state) == "succeeded"
    plan = client.get_plan(job.plan_id)
    assert plan.track == "senato" and plan.converged
    assert isinstance(plan.nodes["speed_mps"], np.ndarray)
    assert plan.nodes["speed_mps"].dtype == np.float64
    n = len(plan.nodes["s_m"])
    assert n > 100 and all(len(v) == n for v in plan.nodes.values())
    # Independent check of the stored nodes: the time column is the CG path length over speed.
    x, y, v, t = (plan.nodes[k] for k in ("x_m", "y_m", "speed_mps", "time_s"))
    dt = np.hypot(np.diff(x), np.diff(y)) / (0.5 * (v[1:] + v[:-1]))
    assert np.allclose(np.cumsum(dt), t[1:] - t[0], rtol=0.01)
    laps = client.list_laps(track="senato", method="mlt-plan")
    assert [l.id for l in laps] == list(job.lap_ids)
    lap = client.get_lap(job.lap_ids[0])
    assert lap.lap_time_s == pytest.approx(plan.lap_time_s)
    assert set(["x_m", "y_m", "speed_mps", "sideslip_rad"]) <= set(lap.trace)


def test_watch_is_resumable_and_metrics_are_arrays(client, senato_plan):
    events = list(client.watch(senato_plan.id))
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    assert events[-1].HasField("job")
    tail = list(client.watch(senato_plan.id, after_sequence=len(events) - 3))
    assert [e.sequence for e in tail] == [len(events) - 2, len(events) - 1, len(events)]
    steps, values = client.metric_history(senato_plan.run_id, "lap_time_s")
    assert steps.dtype == np.int64 and values.dtype == np.float64 and len(steps) > 0
    s2, v2 = client.metric_history(senato_plan.run_id, "lap_time_s", max_points=2)
    assert len(v2) == min(2, len(values))


def test_idempotent_submit_and_listing(client):
    a = client.submit_plan(track="straight", ds_m=2.0, request_id="py-straight", experiment="py")
    b = client.submit_plan(track="straight", ds_m=2.0, request_id="py-straight", experiment="py")
    assert a.id == b.id
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track="straight", ds_m=4.0, request_id="py-straight")
    assert "request_id" in str(e.value)
    client.wait(a.id, timeout_s=60)
    assert a.id in [j.id for j in client.list_jobs(kind="plan", experiment="py")]
    assert any(x.name == "py" for x in client.list_experiments())
    run = client.get_run(a.run_id)
    assert run.params["track"] == "straight"


def test_errors_name_the_field(client):
    with pytest.raises(NotFound) as e:
        client.submit_plan(track="atlantis")
    assert "track.name" in str(e.value)
    with pytest.raises(InvalidArgument) as e:
        client.submit_train(preset="nonsense", track="senato")
    assert "preset" in str(e.value)
    with pytest.raises(NotFound):
        client.get_job("job-424242")
    with pytest.raises(InvalidArgument) as e:
        client.submit_plan(track=("mine", "x_m,y_m\n1,2\nbad\n"))
    assert "track.csv" in str(e.value)


def test_train_streams_then_cancel(client):
    job = client.submit_train(preset="cl-rl", track="straight", episodes=100000)
    seen = 0
    last = 0
    for ev in client.watch(job.id):
        last = ev.sequence
        seen += sum(m.key == "episode_return" for m in ev.metrics.metrics)
        if seen >= 3:
            break
    client.cancel(job.id)
    with pytest.raises(driftlab.JobFailed) as e:
        client.wait(job.id, timeout_s=60)
    assert job_state_name(e.value.job.state) == "cancelled"
    steps, values = client.metric_history(job.run_id, "episode_return")
    assert len(values) >= seen


def test_tracks_health_and_reflection(server, client):
    names = [t.name for t in client.tracks()]
    assert "senato" in names and "straight" in names
    assert client.server_info().version
    # Standard health service: HealthCheckResponse{status: SERVING} is b"\x08\x01".
    check = client.channel.unary_unary("/grpc.health.v1.Health/Check",
                                       request_serializer=lambda x: x,
                                       response_deserializer=lambda x: x)
    assert check(b"", timeout=5) == b"\x08\x01"
    # Server reflection lists the services: ServerReflectionRequest{list_services: ""}.
    info = client.channel.stream_stream(
        "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
        request_serializer=lambda x: x, response_deserializer=lambda x: x)
    reply = b"".join(info(iter([b"\x3a\x00"]), timeout=5))
    for service in (b"driftlab.v1.Jobs", b"driftlab.v1.Sim", b"driftlab.v1.Query"):
        assert service in reply
