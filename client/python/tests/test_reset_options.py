"""reset(options=) against a real server (issue 15): the start position lands where asked, a
new reference or surface rebuilds the session's envs and shows in the reset's info and the
session, and every bad option is refused naming its field (an unknown key before any call)."""
import numpy as np
import pytest

from driftlab import InvalidArgument, NotFound, RemoteEnv, VectorRemoteEnv, adapters
from driftlab.env import RESET_OPTIONS

import standins

START_KEYS = ("track_s_m", "centreline_offset_m", "x_m", "y_m", "yaw_rad", "speed_mps")


@pytest.fixture
def env(server):
    e = RemoteEnv(server.target, track="senato")
    yield e
    e.close()


def test_start_s_m_and_start_fraction_land_where_asked(env):
    length = env.track_length_m
    for s in (0.0, 120.0, 0.5 * length, length - 1.0):
        obs, info = env.reset(seed=1, options={"start_s_m": s})
        assert set(START_KEYS) <= set(info)
        # On the centreline reference: on the centreline there, with no tracking error.
        assert info["track_s_m"] == pytest.approx(s, abs=0.05)
        assert info["centreline_offset_m"] == pytest.approx(0.0, abs=0.05)
        assert obs[0] == pytest.approx(0.0, abs=1e-6)
        assert info["speed_mps"] > 0
        # The episode's progress is counted from there.
        _, _, _, _, step = env.step([0.0, 0.7])
        assert 0 < step["progress_m"] < 3.0
        assert step["x_m"] == pytest.approx(info["x_m"], abs=3.0)
    _, info = env.reset(seed=1, options={"start_fraction": 0.25})
    assert info["track_s_m"] == pytest.approx(0.25 * length, abs=0.05)
    # The start holds for one reset: the next starts at the line again.
    _, info = env.reset(seed=1)
    assert info["track_s_m"] == pytest.approx(0.0, abs=0.05)
    # None values are left out (as if not given).
    _, info = env.reset(seed=1, options={"start_s_m": None, "surface": None})
    assert info["track_s_m"] == pytest.approx(0.0, abs=0.05)


def test_random_start_per_reset_and_back(env):
    starts = {round(env.reset(seed=k, options={"random_start": True})[1]["track_s_m"], 3)
              for k in range(4)}
    assert len(starts) == 4  # Drawn from the seed.
    again = env.reset(seed=2, options={"random_start": True})[1]["track_s_m"]
    assert round(again, 3) in starts  # Reproducible.
    assert env.reset(seed=2)[1]["track_s_m"] == pytest.approx(0.0, abs=0.05)
    # random_start=False on a random-start session: the line.
    rs = RemoteEnv(env._s.client, track="senato", random_start=True)
    try:
        assert rs.reset(seed=2)[1]["track_s_m"] > 1.0
        assert rs.reset(seed=2, options={"random_start": False})[1]["track_s_m"] == \
            pytest.approx(0.0, abs=0.05)
    finally:
        rs.close()


def test_bad_starts_name_their_field(env, server):
    length = env.track_length_m
    with pytest.raises(InvalidArgument) as e:
        env.reset(options={"start_s_m": 5000})
    assert e.value.fields == ["options.start_s_m"]
    shown = f"{length:g}"
    assert e.value.message.startswith(f"options.start_s_m: 5000 is beyond the track's {shown} m"), \
        e.value.message
    for options, field, words in (
            ({"start_s_m": -1.0}, "options.start_s_m", "out of range"),
            ({"start_s_m": length}, "options.start_s_m", "beyond"),
            ({"start_fraction": 1.0}, "options.start_fraction", "1 is out of range [0, 1)"),
            ({"start_s_m": 3.0, "start_fraction": 0.5}, "options.start_fraction", "one start"),
            ({"start_s_m": 3.0, "random_start": True}, "options.random_start", "one start"),
            ({"start_s_m": "far"}, "options.start_s_m", "must be a number"),
            ({"random_start": 1}, "options.random_start", "True or False")):
        with pytest.raises(InvalidArgument) as e:
            env.reset(options=options)
        assert e.value.fields == [field], options
        assert words in e.value.message, e.value.message
    # The env still resets and steps after the refusals.
    env.reset(seed=1)
    env.step([0.0, 0.7])
    straight = RemoteEnv(server.target, track="straight", transport="unary")
    try:
        with pytest.raises(InvalidArgument) as e:
            straight.reset(options={"random_start": True})
        assert e.value.fields == ["options.random_start"]
        assert e.value.message.startswith("options.random_start: the reference on track "
                                          "'straight' is open"), e.value.message
        _, info = straight.reset(options={"start_s_m": 50.0})
        assert info["track_s_m"] == pytest.approx(50.0, abs=0.05)
    finally:
        straight.close()


def test_an_unknown_option_is_refused_naming_it_and_the_known_ones(env):
    with pytest.raises(InvalidArgument) as e:
        env.reset(options={"start_m": 120.0})
    assert e.value.fields == ["options.start_m"]
    assert "'start_m'" in e.value.message
    for key in RESET_OPTIONS:
        assert key in e.value.message
    assert isinstance(e.value, ValueError)
    with pytest.raises(TypeError, match="dict"):
        env.reset(options=[("start_s_m", 1.0)])


def test_a_reference_change_moves_the_lateral_error_reference(env, client, senato_plan):
    plan = client.get_plan(senato_plan)
    offset = np.asarray(plan.nodes["offset_m"])
    s_nodes = np.asarray(plan.nodes["s_m"])
    s = float(s_nodes[np.argmax(np.abs(offset))])  # Where the raceline is farthest out.
    obs_c, info_c = env.reset(seed=1, options={"start_s_m": s})
    lap_c = env.reference_lap_time_s
    assert info_c["reference"] == env.reference == "centreline"
    obs_p, info_p = env.reset(seed=1, options={"start_s_m": s, "reference_plan": senato_plan})
    assert info_p["reference"] == env.reference == senato_plan.plan
    assert env.session.config.reference_plan == senato_plan.plan
    assert client.get_session(env.session_name).config.reference_plan == senato_plan.plan
    assert env.reference_lap_time_s == pytest.approx(plan.lap_time_s, rel=1e-6)
    assert env.reference_lap_time_s != pytest.approx(lap_c)
    # The car starts on the new reference: out on the raceline, with no error to it.
    assert abs(info_p["centreline_offset_m"]) == pytest.approx(np.abs(offset).max(), abs=0.3)
    assert abs(info_p["centreline_offset_m"]) > 1.0
    assert obs_p[0] == pytest.approx(0.0, abs=1e-6)
    # The errors are to the plan now: its sideslip ahead (the centreline's is zero) and speed.
    assert np.all(obs_c[8:18] == 0) and np.abs(obs_p[8:18]).max() > 1e-3
    assert info_p["speed_mps"] != pytest.approx(info_c["speed_mps"], abs=0.1)
    # Later resets keep it; "centreline" goes back, and the same plan again is no rebuild.
    assert env.reset(seed=1)[1]["reference"] == senato_plan.plan
    env.reset(options={"reference": senato_plan.plan})
    _, info = env.reset(seed=1, options={"reference": "centreline", "start_s_m": s})
    assert info["reference"] == "centreline"
    assert info["centreline_offset_m"] == pytest.approx(0.0, abs=0.05)
    assert env.reference_lap_time_s == pytest.approx(lap_c)
    for options, field, words in (
            ({"reference": "fast"}, "options.reference", 'neither "centreline" nor a stored plan'),
            ({"reference": "plans/x"}, "options.reference", "plans/N"),
            ({"reference": 3, "reference_plan": 3}, "options.reference_plan", "not both")):
        with pytest.raises(InvalidArgument) as e:
            env.reset(options=options)
        assert e.value.fields == [field], (options, e.value)
        assert words in e.value.message, e.value.message
    with pytest.raises(NotFound):
        env.reset(options={"reference_plan": 99999})
    assert env.reference == "centreline"


def test_a_surface_change_shows_in_info_and_the_session(env, client, senato_plan):
    lap_tarmac = env.reference_lap_time_s
    _, info = env.reset(seed=1, options={"surface": "gravel"})
    assert info["surface"] == env.surface == "surfaces/gravel"
    assert client.get_session(env.session_name).surface == "surfaces/gravel"
    assert env.session.config.surface == "surfaces/gravel"
    # The centreline's speed profile is the surface's: gravel's peak friction is tarmac's (mu
    # 0.6), snow's half of it, and so are its speeds.
    assert env.reference_lap_time_s == pytest.approx(lap_tarmac)
    _, snow = env.reset(seed=1, options={"surface": "snow"})
    assert snow["surface"] == "surfaces/snow" and env.reference_lap_time_s > 1.2 * lap_tarmac
    assert snow["speed_mps"] < env.reset(seed=1, options={"surface": "tarmac"})[1]["speed_mps"]
    assert env.surface == "surfaces/tarmac"
    assert env.reference_lap_time_s == pytest.approx(lap_tarmac)
    with pytest.raises(InvalidArgument) as e:
        env.reset(options={"surface": "lava"})
    assert e.value.fields == ["options.surface"] and "gravel" in e.value.message
    # A tarmac plan on snow is refused (the session unchanged) unless the mismatch is allowed.
    env.reset(options={"reference_plan": senato_plan})
    with pytest.raises(InvalidArgument) as e:
        env.reset(options={"surface": "snow"})
    assert e.value.fields == ["options.surface"] and "planned on tarmac" in e.value.message
    assert client.get_session(env.session_name).surface == "surfaces/tarmac"
    assert env.reset(seed=1)[1]["reference"] == senato_plan.plan
    mismatch = RemoteEnv(client, track="senato", reference_plan=senato_plan,
                         allow_surface_mismatch=True)
    try:
        _, info = mismatch.reset(options={"surface": "snow"})
        assert info["surface"] == "surfaces/snow" and info["reference"] == senato_plan.plan
        mismatch.step([0.0, 0.7])
    finally:
        mismatch.close()


def test_vector_env_reset_options(server):
    venv = VectorRemoteEnv(3, server.target, track="senato")
    try:
        obs, info = venv.reset(seed=4, options={"start_s_m": 120.0, "surface": "gravel"})
        assert obs.shape[0] == 3
        np.testing.assert_allclose(info["track_s_m"], 120.0, atol=0.05)
        assert info["surface"] == venv.surface == "surfaces/gravel"
        # A new surface is every env's: a reset of some envs may not change it.
        with pytest.raises(InvalidArgument) as e:
            venv._s.reset(env_indices=[0], options={"surface": "snow"})
        assert e.value.fields == ["options.surface"]
        assert e.value.message.startswith("options.surface: a new reference or surface is "
                                          "every env's"), e.value.message
        assert "it lists 1 of 3" in e.value.message
        obs, starts = venv._s.reset(env_indices=[2, 0], options={"start_fraction": 0.5})
        np.testing.assert_allclose(starts["track_s_m"], 0.5 * venv.session.track_length_m,
                                   atol=0.05)
        venv.step(np.tile([0.0, 0.7], (3, 1)))
    finally:
        venv.close()


def test_gymnasium_env_passes_options_through(monkeypatch, server):
    standins.install(monkeypatch)
    env = adapters.GymnasiumEnv(client=server.target, track="senato")
    try:
        _, info = env.reset(seed=1, options={"start_s_m": 200.0})
        assert info["track_s_m"] == pytest.approx(200.0, abs=0.05)
        with pytest.raises(InvalidArgument, match="known ones"):
            env.reset(options={"startpos": 1})
    finally:
        env.close()
