"""The client's conversions, checked against protobuf itself; no server needed."""
import datetime

import grpc
import numpy as np
import pytest

from driftlab import InvalidArgument, Job, Lap, NotFound, resource_name
from driftlab import env as E
from driftlab._stubs import error_details_pb2, pb, status_pb2
from driftlab.client import _set_optional, enum_label, enum_number, track_source
from driftlab.errors import from_rpc_error, from_status


def step_response(n, obs_dim=38, seed=0, ended=()):
    rng = np.random.default_rng(seed)
    m = pb.StepSessionResponse(obs_dim=obs_dim)
    m.observations.extend(rng.normal(size=n * obs_dim).tolist())
    m.rewards.extend(rng.normal(size=n).tolist())
    m.terminated.extend([i in ended for i in range(n)])
    m.truncated.extend([False] * n)
    m.end_reasons.extend([pb.END_REASON_GOAL if i in ended else 0 for i in range(n)])
    for field in ("lap_time_s", "progress_m", "speed_mps", "sideslip_rad", "time_s"):
        getattr(m, field).extend(rng.normal(size=n).tolist())
    m.final_observations.extend(rng.normal(size=len(ended) * obs_dim).tolist())
    m.reward_terms.extend(rng.normal(size=n * len(TERMS)).tolist())
    for field in ("x_m", "y_m", "yaw_rad"):
        getattr(m, field).extend(rng.normal(size=n).tolist())
    return m


TERMS = ("lateral", "heading", "sideslip", "speed", "end")


def expected_one(m, names=TERMS):
    info = {"end_reason": E.END_REASONS[m.end_reasons[0]], "lap_time_s": m.lap_time_s[0],
            "progress_m": m.progress_m[0], "speed_mps": m.speed_mps[0],
            "sideslip_rad": m.sideslip_rad[0], "time_s": m.time_s[0],
            "reward_terms": dict(zip(names, m.reward_terms)) if names else {},
            "x_m": m.x_m[0], "y_m": m.y_m[0], "yaw_rad": m.yaw_rad[0]}
    return np.asarray(m.observations), m.rewards[0], m.terminated[0], m.truncated[0], info


def assert_same_step(got, want):
    assert np.array_equal(got[0], want[0]) and got[0].dtype == np.float64
    assert got[1:4] == want[1:4] and type(got[1]) is float and type(got[2]) is bool
    assert got[4] == want[4]


@pytest.mark.parametrize("ended", [(), (0,)])
def test_one_env_step_decodes_as_protobuf_does(ended):
    m = step_response(1, ended=ended)
    assert_same_step(E._decode_one(m.SerializeToString(), TERMS), expected_one(m))
    # The general walk (any field order, unpacked fields) gives the same.
    assert_same_step(E._decode_one_fields(m.SerializeToString(), TERMS), expected_one(m))


def test_one_env_step_without_term_names_or_pose_still_decodes():
    # An older server's answer (no reward_terms, no pose), and a session whose names are unknown.
    m = step_response(1)
    old = pb.StepSessionResponse()
    old.CopyFrom(m)
    for field in ("reward_terms", "x_m", "y_m", "yaw_rad"):
        old.ClearField(field)
    got = E._decode_one(old.SerializeToString(), TERMS)
    assert got[4]["reward_terms"] == {} and got[4]["x_m"] == 0.0
    assert_same_step(E._decode_one(m.SerializeToString()), expected_one(m, names=()))


def test_one_env_step_in_another_encoding_takes_the_general_path():
    m = step_response(1)
    raw = m.SerializeToString()
    # Rewards written unpacked (wire type 1) and the fields reversed: still valid protobuf.
    fields = E._fields(raw)
    chunks = []
    for number in sorted(fields, reverse=True):
        for wire, value in fields[number]:
            if number == 2:
                chunks.append(bytes([(2 << 3) | 1]) + raw[value[0]:value[0] + 8])
            elif wire == 2:
                offset, length = value
                chunks.append(E._encode_varint((number << 3) | 2) + E._encode_varint(length)
                              + raw[offset:offset + length])
            else:
                chunks.append(bytes([number << 3]) + E._encode_varint(value))
    odd = b"".join(chunks)
    assert pb.StepSessionResponse.FromString(odd) == m
    assert_same_step(E._decode_one(odd, TERMS), expected_one(m))


def test_batch_step_decodes_as_protobuf_does():
    m = step_response(5, ended=(1, 3))
    b = E.StepBatch(m.SerializeToString(), 38)
    assert np.array_equal(b.observations, np.asarray(m.observations).reshape(5, 38))
    assert np.array_equal(b.final_observations,
                          np.asarray(m.final_observations).reshape(2, 38))
    assert b.terminated.tolist() == list(m.terminated) and b.terminated.dtype == bool
    assert b.end_reasons.tolist() == list(m.end_reasons)
    assert E._end_reason_labels(b.end_reasons).tolist() == \
        [E.END_REASONS[e] for e in m.end_reasons]
    assert E._end_reason_labels(np.array([4, 99])).tolist() == ["goal", "none"]
    for field in ("rewards", "lap_time_s", "progress_m", "speed_mps", "sideslip_rad", "time_s",
                  "x_m", "y_m", "yaw_rad"):
        assert np.array_equal(getattr(b, field), np.asarray(getattr(m, field)))
    assert np.array_equal(b.reward_terms, np.asarray(m.reward_terms).reshape(5, len(TERMS)))
    empty = E.StepBatch(pb.StepSessionResponse().SerializeToString(), 38)
    assert empty.observations.shape == (0, 38) and empty.rewards.size == 0


def test_step_requests_parse_as_the_messages():
    actions = np.array([[0.1, 0.7], [-0.3, 1.0]])
    for size in (2, 4):
        bare = E._StepRequests("sessions/0123abcd")(actions.ravel()[:size].tobytes())
        assert pb.StepSessionRequest.FromString(bare) == pb.StepSessionRequest(
            session="sessions/0123abcd", actions=actions.ravel()[:size].tolist())
    wrapped = E._StepRequests("sessions/" + "f" * 200, wrap=b"\x12")  # 2-byte lengths.
    want = pb.SessionRequest(step=pb.StepSessionRequest(session="sessions/" + "f" * 200,
                                                        actions=[0.25, 0.5]))
    assert pb.SessionRequest.FromString(wrapped(np.array([0.25, 0.5]).tobytes())) == want


def bad_request_status(code=3, violations=(("job.spec.plan.ds_m", "must be in [0.1, 20]"),)):
    bad = error_details_pb2.BadRequest()
    for field, description in violations:
        v = bad.field_violations.add()
        v.field, v.description = field, description
    status = status_pb2.Status(code=code, message=f"{violations[0][0]}: {violations[0][1]}")
    status.details.add().Pack(bad)
    return status


class FakeRpcError(grpc.RpcError):
    def __init__(self, code, details, trailers):
        self._code, self._details, self._trailers = code, details, trailers

    def code(self):
        return self._code

    def details(self):
        return self._details

    def trailing_metadata(self):
        return self._trailers


def test_rpc_errors_carry_bad_request_violations():
    status = bad_request_status(violations=(("job.spec.plan.ds_m", "must be in [0.1, 20], got 50"),
                                            ("job.spec.plan.mu", "must be in (0, 3], got 0")))
    err = from_rpc_error(FakeRpcError(grpc.StatusCode.INVALID_ARGUMENT, status.message,
                                      (("grpc-status-details-bin", status.SerializeToString()),)))
    assert isinstance(err, InvalidArgument) and isinstance(err, ValueError)
    assert err.code == grpc.StatusCode.INVALID_ARGUMENT
    assert err.message == "job.spec.plan.ds_m: must be in [0.1, 20], got 50"
    assert err.violations == [("job.spec.plan.ds_m", "must be in [0.1, 20], got 50"),
                              ("job.spec.plan.mu", "must be in (0, 3], got 0")]
    assert err.violations[1].field == "job.spec.plan.mu" and err.fields[0] == "job.spec.plan.ds_m"
    # Without the trailer, or with a broken one: the code and message alone.
    plain = from_rpc_error(FakeRpcError(grpc.StatusCode.NOT_FOUND, "no such job", None))
    assert isinstance(plain, NotFound) and plain.violations == []
    broken = from_rpc_error(FakeRpcError(grpc.StatusCode.INVALID_ARGUMENT, "x",
                                         (("grpc-status-details-bin", b"\xff\xff"),)))
    assert broken.violations == [] and broken.message == "x"


def test_in_band_stream_errors_raise_like_the_unary_call():
    status = bad_request_status(violations=(("actions[1]", "must be in [0.3, 1], got 5"),))
    raw = pb.SessionResponse(error=status).SerializeToString()
    with pytest.raises(InvalidArgument) as e:
        E._session_response(raw, 2)
    assert e.value.violations == [("actions[1]", "must be in [0.3, 1], got 5")]
    assert str(e.value) == str(from_status(status))
    step = step_response(1)
    assert E._session_response(pb.SessionResponse(step=step).SerializeToString(), 2) == \
        step.SerializeToString()
    with pytest.raises(ValueError):
        E._session_response(pb.SessionResponse(step=step).SerializeToString(), 1)


def test_resource_names_take_bare_names():
    assert resource_name("jobs", 3) == resource_name("jobs", "3") == "jobs/3"
    assert resource_name("jobs", "jobs/3") == "jobs/3"
    assert resource_name("jobs", np.int64(3)) == "jobs/3"
    assert resource_name("tracks", "senato") == "tracks/senato"
    assert resource_name("experiments", "foo") == "experiments/foo"
    assert resource_name("plans", None) == resource_name("plans", "") == ""
    assert resource_name("jobs", "runs/5") == "runs/5"  # Not ours to fix: the server refuses it.
    with pytest.raises(TypeError):
        resource_name("jobs", True)
    job = Job(pb.Job(name="jobs/3", run="runs/4",
                     plan_result=pb.PlanJobResult(plan="plans/2", lap="laps/9")))
    assert resource_name("jobs", job) == "jobs/3" and resource_name("runs", job) == "runs/4"
    assert resource_name("plans", job) == "plans/2" and resource_name("laps", job) == "laps/9"
    assert track_source("senato") == pb.TrackSource(track="tracks/senato")
    assert track_source(("mine", "x_m,y_m\n")) == pb.TrackSource(csv="x_m,y_m\n", csv_name="mine")


def test_optional_fields_are_set_only_when_given():
    spec = pb.PlanJobSpec()
    _set_optional(spec, ds_m=None, boundary_margin_m=0.0, threads=0, mu=None)
    assert spec.HasField("boundary_margin_m") and spec.boundary_margin_m == 0.0
    assert spec.HasField("threads") and not spec.HasField("ds_m") and not spec.HasField("mu")


def test_enums_as_lower_case_labels():
    assert enum_label(pb.JobState.DESCRIPTOR, pb.JOB_STATE_SUCCEEDED) == "succeeded"
    assert enum_label(pb.Preset.DESCRIPTOR, pb.PRESET_MLT_TGRL) == "mlt-tgrl"
    assert enum_label(pb.EndReason.DESCRIPTOR, pb.END_REASON_U_TURN) == "u_turn"
    assert enum_label(pb.EndReason.DESCRIPTOR, 0) == "none"
    assert enum_number(pb.Preset.DESCRIPTOR, "cl-rl", "f") == pb.PRESET_CL_RL
    assert enum_number(pb.Preset.DESCRIPTOR, "PRESET_CAI2020", "f") == pb.PRESET_CAI2020
    assert enum_number(pb.JobKind.DESCRIPTOR, None, "f") == 0
    with pytest.raises(InvalidArgument) as e:
        enum_number(pb.Preset.DESCRIPTOR, "nonsense", "job.spec.train.preset")
    assert e.value.fields == ["job.spec.train.preset"]


def test_results_convert_timestamps_enums_and_traces():
    msg = pb.Job(name="jobs/7", kind=pb.JOB_KIND_PLAN, state=pb.JOB_STATE_RUNNING)
    msg.create_time.FromDatetime(datetime.datetime(2026, 3, 1, 12, 30, 5, 250000))
    job = Job(msg)
    assert job.create_time == datetime.datetime(2026, 3, 1, 12, 30, 5, 250000,
                                                tzinfo=datetime.timezone.utc)
    assert job.create_time.utcoffset() == datetime.timedelta(0)
    assert job.start_time is None and job.end_time is None and job.error is None
    msg.start_time.SetInParent()  # Set but empty (the epoch): read as unset too.
    assert Job(msg).start_time is None
    assert (job.kind, job.state, job.id, job.done) == ("plan", "running", 7, False)
    lap = Lap(pb.Lap(name="laps/2", end_reason=pb.END_REASON_GOAL,
                     statistics=pb.LapStatistics(laps=1, speed_max_mps=31.5),
                     trace=pb.Trace(columns=["s_m", "x_m"], rows=3,
                                    values=[0, 1, 2, 10, 11, 12])))
    assert lap.end_reason == "goal" and lap.speed_max_mps == 31.5
    assert lap.trace["x_m"].tolist() == [10, 11, 12] and lap.trace["s_m"].dtype == np.float64
    failed = Job(pb.Job(name="jobs/1", state=pb.JOB_STATE_CANCELLED,
                        error=status_pb2.Status(code=1, message="cancelled")))
    assert failed.error.code == grpc.StatusCode.CANCELLED and failed.result is None
