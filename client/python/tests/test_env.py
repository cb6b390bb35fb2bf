"""RemoteEnv and VectorRemoteEnv conformance to the Gymnasium API, over both transports."""
import asyncio

import numpy as np
import pytest

from driftlab import FailedPrecondition, InvalidArgument, RemoteEnv, VectorRemoteEnv

# "stream-sync" is the stream's fallback where grpcio's internal API differs.
TRANSPORTS = ("stream", "unary", "stream-sync")


def rollout(env, seed, steps=60):
    """Everything the env returned for `steps` steps of a fixed action sequence."""
    obs, info = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step([0.05 * np.sin(0.3 * k), 0.7])
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def long_rollout(env, seed, steps):
    """As rollout, over `steps` steps and as many episodes as they take (resets without a
    seed after the first)."""
    out = [env.reset(seed=seed)[0]]
    for k in range(steps):
        step = env.step([0.05 * np.sin(0.3 * k), 0.7])
        out.append(step)
        if step[2] or step[3]:
            out.append((env.reset()[0], 0.0, False, False, {}))
    return out


def same(a, b):
    """Bit-for-bit equality of two rollouts (observations, rewards, flags and info)."""
    if len(a) != len(b) or not np.array_equal(a[0], b[0]):
        return False
    for x, y in zip(a[1:], b[1:]):
        if not np.array_equal(x[0], y[0]) or x[1:] != y[1:]:
            return False
    return True


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_spaces_shapes_and_dtypes(client, transport):
    env = RemoteEnv(client, track="senato", transport=transport)
    assert env.observation_space.shape == (38,)
    assert env.action_space.shape == (2,)
    assert env.action_space.low.tolist() == [-0.8, 0.3]  # The trainer's env (docs/trainer.md).
    assert env.action_space.high.tolist() == [0.8, 1.0]
    assert env.observation_space.names[0] == "e_y_m"
    obs, info = env.reset(seed=3)
    assert obs.shape == (38,) and obs.dtype == np.float64 and obs.flags.writeable
    assert env.observation_space.contains(obs)
    assert info["session"] == env.session_name
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (38,) and isinstance(reward, float)
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    assert {"end_reason", "lap_time_s", "progress_m", "speed_mps", "sideslip_rad",
            "time_s"} <= set(info)
    assert info["end_reason"] == "none" and info["time_s"] == pytest.approx(env.control_period_s)
    env.close()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_same_seed_same_trajectory(client, transport):
    env = RemoteEnv(client, track="senato", randomise=True, transport=transport)
    a, b = rollout(env, 7), rollout(env, 7)
    c = rollout(env, 8)
    assert same(a, b)
    # Randomised friction and mass: another seed, another trajectory.
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a[1:], c[1:]))
    env.close()


def test_stream_and_unary_give_identical_results(client):
    """Issue 10: the stream is only a faster way to the same results."""
    kwargs = dict(track="senato", randomise=True, action_latency=True)
    stream = RemoteEnv(client, transport="stream", **kwargs)
    unary = RemoteEnv(client, transport="unary", **kwargs)
    fallback = RemoteEnv(client, transport="stream-sync", **kwargs)
    assert type(stream._s._transport).__name__ == "_CoreStream"  # Not silently the fallback.
    for seed in (1, 0, 12):
        a, b = long_rollout(stream, seed, 150), long_rollout(unary, seed, 150)
        assert sum(x[2] or x[3] for x in a[1:]) >= 2  # Several episodes.
        assert same(a, b)
        assert same(long_rollout(fallback, seed, 150), b)
    fallback.close()
    # Ended episodes too: both refuse the next step alike.
    for env in (stream, unary):
        env.reset(seed=2)
        for _ in range(2000):
            out = env.step([0.8, 1.0])
            if out[2] or out[3]:
                break
        assert out[2]
        with pytest.raises(FailedPrecondition):
            env.step([0.0, 0.7])
    stream.close()
    unary.close()
    vs = VectorRemoteEnv(3, client, track="straight", max_steps=7, randomise=True,
                         transport="stream")
    vu = VectorRemoteEnv(3, client, track="straight", max_steps=7, randomise=True,
                         transport="unary")
    oa, ob = vs.reset(seed=4)[0], vu.reset(seed=4)[0]
    assert np.array_equal(oa, ob)
    actions = np.array([[0.0, 0.8], [0.1, 0.9], [-0.1, 0.6]])
    for _ in range(16):  # Two auto-resets of every env.
        a, b = vs.step(actions), vu.step(actions)
        for x, y in zip(a[:4], b[:4]):
            assert np.array_equal(x, y)
        assert a[4].keys() == b[4].keys()
        for key in a[4]:
            if key == "final_observation":
                assert all(np.array_equal(x, y) for x, y in zip(a[4][key], b[4][key]))
            elif key == "reward_terms":  # {name: [num_envs]}
                assert a[4][key].keys() == b[4][key].keys()
                assert all(np.array_equal(a[4][key][k], b[4][key][k]) for k in a[4][key])
            else:
                assert np.array_equal(a[4][key], b[4][key])
    vs.close()
    vu.close()


def test_stream_falls_back_to_the_public_api(client, monkeypatch):
    from driftlab import env as E
    monkeypatch.setattr(E, "_core_available", lambda: False)
    env = RemoteEnv(client, track="straight")
    assert type(env._s._transport).__name__ == "_SyncStream"
    unary = RemoteEnv(client, track="straight", transport="unary")
    assert same(rollout(env, 3, steps=30), rollout(unary, 3, steps=30))
    env.close()
    unary.close()


def test_zero_seed_is_seed_zero(client):
    # random_start draws the start point from the seed: the first observation shows the seed.
    zero = RemoteEnv(client, track="senato", random_start=True, seed=0)
    default = RemoteEnv(client, track="senato", random_start=True)
    a = zero.reset()[0]       # The session's seed: 0.
    b = default.reset()[0]    # The default: 1.
    assert not np.array_equal(a, b)
    assert np.array_equal(a, default.reset(seed=0)[0])
    assert np.array_equal(b, zero.reset(seed=1)[0])
    zero.close()
    default.close()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_terminated_versus_truncated(client, transport):
    env = RemoteEnv(client, track="straight", max_steps=5, transport=transport)
    env.reset(seed=1)
    flags = [env.step([0.0, 0.8])[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    with pytest.raises(FailedPrecondition):
        env.step([0.0, 0.8])  # The episode ended: reset first.
    crash = RemoteEnv(client, track="straight", transport=transport)
    crash.reset(seed=1)
    for _ in range(400):
        obs, r, terminated, truncated, info = crash.step([0.8, 1.0])  # Full lock: off the road.
        if terminated or truncated:
            break
    assert terminated and not truncated and info["end_reason"] in ("collision", "u_turn")
    env.close()
    crash.close()


def test_bad_actions_are_refused_alike_by_every_transport(client):
    errors = {}
    for transport in TRANSPORTS:
        env = RemoteEnv(client, track="straight", transport=transport)
        env.reset(seed=1)
        errors[transport] = []
        for action in ([0.0, 1.5], [np.nan, 0.7], [0.0, 0.7, 0.1]):
            with pytest.raises(InvalidArgument) as e:
                env.step(action)
            errors[transport].append((str(e.value), e.value.violations))
        obs, reward, *_ = env.step([0.0, 0.7])  # Still usable: the stream goes on.
        assert obs.shape == (38,)
        env.close()
    (message, violations), nan, size = errors["unary"]
    # The field is request-relative and names the element (StepSessionRequest.actions[1]); the
    # description gives the env, the element's name, the value and its range.
    assert [v.field for v in violations] == ["actions[1]"]
    assert "throttle" in violations[0].description and "1.5" in violations[0].description
    assert message == f"INVALID_ARGUMENT: {violations[0].field}: {violations[0].description}"
    assert nan[1][0].field == "actions[0]"
    # The stream answers with the error the unary call returns.
    assert errors["stream"] == errors["unary"] == errors["stream-sync"]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_vector_env_auto_resets(client, transport):
    venv = VectorRemoteEnv(4, client, track="straight", max_steps=10, transport=transport)
    obs, _ = venv.reset(seed=5)
    assert obs.shape == (4, 38)
    assert venv.action_space.shape == (4, 2) and venv.single_action_space.shape == (2,)
    ended_once = False
    for _ in range(12):
        obs, rewards, terminated, truncated, info = venv.step(np.tile([0.0, 0.8], (4, 1)))
        assert obs.shape == (4, 38) and rewards.shape == (4,) and terminated.dtype == bool
        if (terminated | truncated).any():
            ended_once = True
            assert info["_final_observation"].any()
            assert list(info["end_reason"][truncated]) == ["max_steps"] * int(truncated.sum())
            i = int(np.flatnonzero(info["_final_observation"])[0])
            assert info["final_observation"][i].shape == (38,)
            assert not np.array_equal(info["final_observation"][i], obs[i])
    assert ended_once
    venv.close()


def test_envs_interleave_and_run_inside_an_event_loop(client):
    # Two stream envs (a call each on one channel) stepped in turn; and stepped from a coroutine
    # (as in a notebook, where the thread already runs a loop).
    a = RemoteEnv(client, track="straight")
    b = RemoteEnv(client, track="straight")
    a.reset(seed=1)
    b.reset(seed=1)
    for _ in range(20):
        oa, ob = a.step([0.0, 0.7])[0], b.step([0.0, 0.7])[0]
        assert np.array_equal(oa, ob)

    async def inside():
        return a.step([0.0, 0.7])[0], b.step([0.0, 0.7])[0]

    oa, ob = asyncio.run(inside())
    assert np.array_equal(oa, ob)
    a.close()
    b.close()


def test_plan_reference(client, senato_plan):
    env = RemoteEnv(client, track="senato", reference_plan=senato_plan.plan)
    assert env.reference_lap_time_s == pytest.approx(client.get_plan(senato_plan).lap_time_s)
    env.close()
    with pytest.raises(ValueError):
        RemoteEnv(client, track="senato", transport="telepathy")


def test_a_float32_policy_output_at_the_bound_is_accepted(client):
    """float32 0.8 is 0.800000012: the bound, not a refusal; a real excess still names itself."""
    env = RemoteEnv(client, track="senato")
    env.reset(seed=1)
    action = np.array([0.8, 1.0], dtype=np.float32)
    assert float(action[0]) > 0.8
    obs, reward, terminated, truncated, info = env.step(action)
    assert obs.shape == (38,)
    with pytest.raises(InvalidArgument) as e:
        env.step([0.800002, 1.0])
    assert "0.800002 is outside [-0.8, 0.8]" in str(e.value)
    env.close()
