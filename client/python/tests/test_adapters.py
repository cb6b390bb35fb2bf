"""driftlab.adapters against local stand-ins of Gymnasium and stable-baselines3 (standins.py) and
a real server; and against the real libraries where they are importable."""
import numpy as np
import pytest

import standins
from driftlab import RemoteEnv, VectorRemoteEnv, adapters

STEER_THROTTLE = [0.05, 0.7]


def actions(n, k):
    return np.tile([0.05 * np.sin(0.3 * k), 0.7], (n, 1))


def test_adapters_absent_are_import_errors(monkeypatch):
    standins.install(monkeypatch, gymnasium=False, sb3=False)
    assert adapters.register_gymnasium() is False
    for name in ("GymnasiumEnv", "GymnasiumVectorEnv", "Sb3VecEnv"):
        with pytest.raises(ImportError, match="not importable"):
            getattr(adapters, name)


def test_gymnasium_make_matches_remote_env(monkeypatch, server):
    standins.install(monkeypatch)
    import gymnasium
    assert adapters.register_gymnasium() and adapters.register_gymnasium()  # Idempotent.
    spec = gymnasium.registry["driftlab/Drift-v0"]
    assert spec.vector_entry_point == "driftlab.adapters:make_gymnasium_vector_env"
    env = gymnasium.make("driftlab/Drift-v0", client=server.target, track="senato")
    ref = RemoteEnv(server.target, track="senato")
    try:
        assert isinstance(env, gymnasium.Env)
        assert isinstance(env.observation_space, gymnasium.spaces.Box)
        assert isinstance(env.action_space, gymnasium.spaces.Box)
        obs, info = env.reset(seed=4, options=None)
        assert isinstance(info, dict) and env.observation_space.shape == obs.shape
        assert obs.dtype == env.observation_space.dtype == np.float64
        np.testing.assert_array_equal(obs, ref.reset(seed=4)[0])
        for _ in range(5):
            step = env.step(STEER_THROTTLE)
            want = ref.step(STEER_THROTTLE)
            assert len(step) == 5
            o, r, terminated, truncated, info = step
            np.testing.assert_array_equal(o, want[0])
            assert (r, terminated, truncated) == want[1:4]
            assert isinstance(terminated, bool) and isinstance(truncated, bool)
            assert info["progress_m"] == want[4]["progress_m"]
        assert env.action_space.contains(np.array(STEER_THROTTLE))
        with pytest.raises(ValueError, match="renders nothing"):
            gymnasium.make("driftlab/Drift-v0", client=server.target, render_mode="human")
    finally:
        env.close()
        ref.close()


def test_gymnasium_vector_env_same_step_autoreset(monkeypatch, server):
    standins.install(monkeypatch)
    import gymnasium
    adapters.register_gymnasium()
    n, max_steps = 3, 12
    venv = gymnasium.make_vec("driftlab/Drift-v0", num_envs=n, client=server.target,
                              track="senato", max_steps=max_steps,
                              autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    ref = VectorRemoteEnv(n, server.target, track="senato", max_steps=max_steps)
    try:
        assert isinstance(venv, gymnasium.vector.VectorEnv) and venv.num_envs == n
        assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
        assert venv.remote.autoreset_mode == "same-step"
        assert venv.single_observation_space.shape == (ref.single_observation_space.shape)
        assert venv.observation_space.shape == (n,) + venv.single_observation_space.shape
        assert venv.action_space.shape == (n, 2)
        obs, info = venv.reset(seed=[7, 8, 9])
        np.testing.assert_array_equal(obs, ref.reset(seed=7)[0])
        with pytest.raises(ValueError, match="consecutive"):
            venv.reset(seed=[7, 9, 8])
        venv.reset(seed=7)
        for k in range(max_steps):
            obs, rewards, terminated, truncated, info = venv.step(actions(n, k))
            want = ref.step(actions(n, k))
            np.testing.assert_array_equal(obs, want[0])
            np.testing.assert_array_equal(rewards, want[1])
            assert rewards.shape == terminated.shape == truncated.shape == (n,)
            assert info["_progress_m"].all()
            if "reward_terms" in want[4]:  # Nested dicts keep their masks too.
                assert info["_reward_terms"].all()
                for name, value in want[4]["reward_terms"].items():
                    np.testing.assert_array_equal(info["reward_terms"][name], value)
                    assert info["reward_terms"]["_" + name].all()
            ended = terminated | truncated
            if ended.any():
                np.testing.assert_array_equal(info["_final_obs"], ended)
                assert info["_final_observation"] is info["_final_obs"]
                np.testing.assert_array_equal(info["_final_info"], ended)
                for i in np.flatnonzero(ended):
                    np.testing.assert_array_equal(info["final_obs"][i],
                                                  want[4]["final_observation"][i])
                    assert venv.single_observation_space.shape == info["final_obs"][i].shape
                assert info["final_info"]["end_reason"].shape == (n,)
            else:
                assert "final_obs" not in info
        assert ended.all() and truncated.all()  # Every env hit max_steps at the last step.
        venv.close()
        assert venv.closed and venv.remote._s.closed
    finally:
        venv.close()
        ref.close()


def test_gymnasium_vector_env_next_step_autoreset_is_the_default(monkeypatch, server):
    """Gymnasium 1.0's NEXT_STEP: the ending step returns the last observation (no final_obs);
    the next one returns the new episode's first (that of a same-step twin's reset, seed for
    seed), reward 0, not terminated or truncated, whatever the action; then the episode runs."""
    standins.install(monkeypatch)
    import gymnasium
    adapters.register_gymnasium()
    n, max_steps = 2, 6
    venv = gymnasium.make_vec("driftlab/Drift-v0", num_envs=n, client=server.target,
                              track="senato", max_steps=max_steps, random_start=True)
    ref = VectorRemoteEnv(n, server.target, track="senato", max_steps=max_steps,
                          random_start=True)
    try:
        assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
        assert type(venv).metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
        assert venv.remote.autoreset_mode == "next-step"
        np.testing.assert_array_equal(venv.reset(seed=3)[0], ref.reset(seed=3)[0])
        for k in range(max_steps):
            obs, rewards, terminated, truncated, info = venv.step(actions(n, k))
            want = ref.step(actions(n, k))
            np.testing.assert_array_equal(rewards, want[1])
            if k < max_steps - 1:
                np.testing.assert_array_equal(obs, want[0])
        # The ending step: the last observation itself, and no final_obs.
        assert truncated.all() and "final_obs" not in info and "final_observation" not in info
        np.testing.assert_array_equal(obs, np.stack(want[4]["final_observation"]))
        # The next step resets instead of stepping, ignoring the (out-of-range) actions.
        obs, rewards, terminated, truncated, info = venv.step(np.full((n, 2), 5.0))
        np.testing.assert_array_equal(obs, want[0])  # The twin's same-step reset: same seeds.
        assert (rewards == 0).all() and not terminated.any() and not truncated.any()
        assert (info["end_reason"] == "none").all() and (info["time_s"] == 0).all()
        assert info["_end_reason"].all()
        # Then the new episodes step on as the twin's.
        obs, rewards, *_ = venv.step(actions(n, 0))
        want = ref.step(actions(n, 0))
        np.testing.assert_array_equal(obs, want[0])
        np.testing.assert_array_equal(rewards, want[1])
        # A reset clears the pending autoreset.
        for k in range(max_steps - 1):
            truncated = venv.step(actions(n, k))[3]
        assert truncated.all()
        venv.reset(seed=3)
        obs, rewards, *_ = venv.step(actions(n, 0))
        assert (rewards != 0).all()
        with pytest.raises(ValueError, match="next-step, but autoreset_mode is same-step"):
            adapters.GymnasiumVectorEnv(env=venv.remote, autoreset_mode="same-step")
        same = adapters.GymnasiumVectorEnv(env=ref)  # With env=: that env's mode.
        assert same.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
        with pytest.raises(ValueError, match="autoreset_mode must be one of"):
            adapters.GymnasiumVectorEnv(num_envs=1, client=server.target,
                                        autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED)
        with pytest.raises(ValueError, match="same-step"):
            adapters.Sb3VecEnv(env=venv.remote)
    finally:
        venv.close()
        ref.close()


def test_vector_autoreset_mode_strings_without_the_enum(monkeypatch, server):
    """Without gymnasium.vector.AutoresetMode (Gymnasium 1.0), metadata holds its value."""
    standins.install(monkeypatch)
    import gymnasium
    monkeypatch.delattr(gymnasium.vector, "AutoresetMode")
    adapters._classes.clear()
    try:
        venv = adapters.GymnasiumVectorEnv(num_envs=1, client=server.target, track="senato")
        assert venv.metadata["autoreset_mode"] == "NextStep"
        venv.close()
        venv = adapters.GymnasiumVectorEnv(num_envs=1, client=server.target, track="senato",
                                           autoreset_mode="SAME_STEP")
        assert venv.metadata["autoreset_mode"] == "SameStep"
        venv.close()
    finally:
        adapters._classes.clear()


def test_sb3_vec_env(monkeypatch, server):
    standins.install(monkeypatch)
    from stable_baselines3.common.vec_env import VecEnv
    n, max_steps = 2, 10
    vec = adapters.Sb3VecEnv(num_envs=n, client=server.target, track="senato",
                             max_steps=max_steps)
    ref = VectorRemoteEnv(n, server.target, track="senato", max_steps=max_steps)
    try:
        assert isinstance(vec, VecEnv) and vec.num_envs == n and vec.render_mode is None
        assert vec.observation_space.shape == ref.single_observation_space.shape
        assert vec.action_space.shape == (2,)
        assert vec.seed(5) == [5, 6]
        obs = vec.reset()
        np.testing.assert_array_equal(obs, ref.reset(seed=5)[0])
        for k in range(max_steps):
            obs, rewards, dones, infos = vec.step(actions(n, k))
            want = ref.step(actions(n, k))
            np.testing.assert_array_equal(obs, want[0])
            assert rewards.dtype == np.float32 and dones.dtype == bool
            np.testing.assert_allclose(rewards, want[1], rtol=1e-6)
            assert isinstance(infos, list) and len(infos) == n
            assert infos[0]["progress_m"] == want[4]["progress_m"][0]
            for name, value in want[4].get("reward_terms", {}).items():
                assert infos[1]["reward_terms"][name] == value[1]
            for i in range(n):
                assert ("terminal_observation" in infos[i]) == bool(dones[i])
        assert dones.all()
        for i in range(n):
            np.testing.assert_array_equal(infos[i]["terminal_observation"],
                                          want[4]["final_observation"][i])
            assert infos[i]["TimeLimit.truncated"] is True
        assert vec.get_attr("num_envs") == [n, n]
        assert vec.get_attr("surface", indices=[1]) == [ref.surface]
        vec.set_attr("note", "x")
        assert vec.get_attr("note", 0) == ["x"]
        assert vec.env_is_wrapped(object) == [False, False]
        results = vec.env_method("reset", seed=1, indices=[0, 1])  # One call, shared session.
        assert len(results) == 2 and results[0] is results[1]
        assert results[0][0].shape == (n,) + ref.single_observation_space.shape
    finally:
        vec.close()
        ref.close()


def test_real_gymnasium_when_installed(server):
    gymnasium = pytest.importorskip("gymnasium")
    import driftlab  # noqa: F401  (registers driftlab/Drift-v0)
    env = gymnasium.make("driftlab/Drift-v0", client=server.target, track="senato")
    try:
        obs, _ = env.reset(seed=1)
        assert env.observation_space.shape == obs.shape
        assert len(env.step(env.action_space.sample())) == 5
    finally:
        env.close()


def test_real_sb3_when_installed(server):
    pytest.importorskip("stable_baselines3")
    vec = adapters.Sb3VecEnv(num_envs=2, client=server.target, track="senato", max_steps=5)
    try:
        assert vec.reset().shape[0] == 2
        assert len(vec.step(np.tile(STEER_THROTTLE, (2, 1)))) == 4
    finally:
        vec.close()
