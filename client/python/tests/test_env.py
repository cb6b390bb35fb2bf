"""RemoteEnv and VectorRemoteEnv conformance to the Gymnasium API."""
import numpy as np
import pytest

from driftlab import FailedPrecondition, InvalidArgument, RemoteEnv, VectorRemoteEnv


def rollout(env, seed, steps=60):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step([0.05 * np.sin(0.3 * k), 0.7])
        out.append(np.append(obs, reward))
        if terminated or truncated:
            break
    return out


def test_spaces_shapes_and_dtypes(client):
    env = RemoteEnv(client, track="senato")
    assert env.observation_space.shape == (38,)
    assert env.action_space.shape == (2,)
    assert env.action_space.low.tolist() == [-0.8, 0.3]  # The trainer's env (docs/trainer.md).
    assert env.action_space.high.tolist() == [0.8, 1.0]
    obs, info = env.reset(seed=3)
    assert obs.shape == (38,) and obs.dtype == np.float64
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (38,) and isinstance(reward, float)
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    assert {"end_reason", "lap_time_s", "progress_m", "speed_mps"} <= set(info)
    env.close()


def test_same_seed_same_trajectory(client):
    env = RemoteEnv(client, track="senato", randomise=True)
    a, b = rollout(env, 7), rollout(env, 7)
    c = rollout(env, 8)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    # Randomised friction and mass: another seed, another trajectory.
    assert not all(np.array_equal(x, y) for x, y in zip(a[1:], c[1:]))
    env.close()


def test_terminated_versus_truncated(client):
    env = RemoteEnv(client, track="straight", max_steps=5)
    env.reset(seed=1)
    flags = [env.step([0.0, 0.8])[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    with pytest.raises(FailedPrecondition):
        env.step([0.0, 0.8])  # The episode ended: reset first.
    crash = RemoteEnv(client, track="straight")
    crash.reset(seed=1)
    for _ in range(400):
        obs, r, terminated, truncated, info = crash.step([0.8, 1.0])  # Full lock: off the road.
        if terminated or truncated:
            break
    assert terminated and not truncated and info["end_reason"] in ("collision", "u_turn")
    env.close()
    crash.close()


def test_bad_actions_are_refused(client):
    env = RemoteEnv(client, track="straight")
    env.reset(seed=1)
    with pytest.raises(InvalidArgument) as e:
        env.step([0.0, 1.5])
    assert "actions[1]" in str(e.value)
    with pytest.raises(InvalidArgument):
        env.step([np.nan, 0.7])
    with pytest.raises(InvalidArgument):
        env.step([0.0, 0.7, 0.1])
    env.step([0.0, 0.7])  # Still usable.
    env.close()


def test_vector_env_auto_resets(client):
    venv = VectorRemoteEnv(4, client, track="straight", max_steps=10)
    obs, _ = venv.reset(seed=5)
    assert obs.shape == (4, 38)
    assert venv.action_space.shape == (4, 2)
    ended_once = False
    for _ in range(12):
        obs, rewards, terminated, truncated, info = venv.step(np.tile([0.0, 0.8], (4, 1)))
        assert obs.shape == (4, 38) and rewards.shape == (4,) and terminated.dtype == bool
        if (terminated | truncated).any():
            ended_once = True
            assert info["_final_observation"].any()
            i = int(np.flatnonzero(info["_final_observation"])[0])
            assert info["final_observation"][i].shape == (38,)
    assert ended_once
    venv.close()


def test_plan_reference(client, senato_plan):
    env = RemoteEnv(client, track="senato", reference_plan_id=senato_plan.plan_id)
    assert env.reference_lap_time_s == pytest.approx(client.get_plan(senato_plan.plan_id).lap_time_s)
    env.close()


def test_wire_decoding_matches_protobuf():
    from driftlab._stubs import pb
    from driftlab.env import _packed_doubles
    rng = np.random.default_rng(0)
    m = pb.StepResponse(obs_dim=38)
    m.observations.extend(rng.normal(size=3 * 38).tolist())
    m.rewards.extend([1.5, -2.0, 3.0])
    m.terminated.extend([True, False, True])
    m.end_reasons.extend([1, 0, 4])
    m.final_observations.extend(rng.normal(size=2 * 38).tolist())
    raw = m.SerializeToString()
    got = _packed_doubles(raw, (1, 11, 2))
    assert np.array_equal(got[1], np.asarray(m.observations))
    assert np.array_equal(got[11], np.asarray(m.final_observations))
    assert np.array_equal(got[2], np.asarray(m.rewards))
    assert _packed_doubles(pb.StepResponse().SerializeToString(), (1,))[1].size == 0
