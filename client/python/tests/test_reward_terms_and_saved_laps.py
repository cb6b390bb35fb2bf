"""The reward terms in info (recomputed here from the observation with docs/env.md's weights) and
laps driven from Python saved to the store (Client.save_lap, LapRecorder, record_lap)."""
import math

import numpy as np
import pytest

from driftlab import InvalidArgument, RemoteEnv, VectorRemoteEnv
from driftlab.env import LapRecorder, record_lap

TERMS = ["lateral", "heading", "sideslip", "speed", "end"]


def expected_terms(obs, speed_mps, end_reason, time_s):
    """The paper preset's reward in parts (docs/env.md, "Reward terms"), from the observation's
    tracking errors e_y_m, e_psi_rad, e_beta_rad, e_v_mps (indices 0, 2, 4, 6)."""
    k = 0.5 if abs(speed_mps) < 5.0 else 1.0
    psi, beta = math.degrees(obs[2]), math.degrees(obs[4])
    failed = end_reason in ("collision", "rollover", "u_turn")
    return {"lateral": k * 20 * math.exp(-obs[0] ** 2 / 8.0),
            "heading": k * 40 * (2 * math.exp(-psi ** 2 / 3200.0) - 1),
            "sideslip": k * 20 * (2 * math.exp(-beta ** 2 / 3200.0) - 1),
            "speed": k * 40 * math.exp(-obs[6] ** 2 / 5.0),
            "end": -1e5 * math.exp(-0.05 * time_s) if failed else 0.0}


@pytest.mark.parametrize("transport", ["stream", "unary"])
def test_reward_terms_recompute_and_sum_to_the_reward(client, transport):
    env = RemoteEnv(client, track="senato", transport=transport)
    assert list(env.session.reward_term_names) == TERMS
    env.reset(seed=2)
    ended = None
    for step in range(400):
        obs, reward, terminated, truncated, info = env.step([0.8, 1.0])  # Hard left: a crash.
        terms = info["reward_terms"]
        assert list(terms) == TERMS
        want = expected_terms(obs, info["speed_mps"], info["end_reason"], info["time_s"])
        for name in TERMS:
            assert terms[name] == pytest.approx(want[name], rel=1e-9, abs=1e-9), (step, name)
        assert sum(terms.values()) == pytest.approx(reward, rel=1e-12, abs=1e-9)
        if terminated or truncated:
            ended = info["end_reason"]
            break
    assert ended == "collision" and terms["end"] < -1e4
    env.close()


def test_vector_env_reward_terms_sum_to_the_rewards(client):
    env = VectorRemoteEnv(3, client, track="senato")
    env.reset(seed=4)
    for _ in range(30):
        obs, rewards, terminated, truncated, info = env.step([[0.0, 0.7], [0.3, 0.9], [0.8, 1.0]])
        terms = info["reward_terms"]
        assert list(terms) == TERMS and all(v.shape == (3,) for v in terms.values())
        np.testing.assert_allclose(sum(terms.values()), rewards, rtol=1e-12, atol=1e-9)
        assert info["x_m"].shape == (3,) and info["yaw_rad"].shape == (3,)
    env.close()


def test_a_recorded_episode_is_saved_and_listed_with_the_servers_statistics(client):
    env = RemoteEnv(client, track="senato")
    rec = record_lap(env, lambda obs: [0.02 - 0.05 * obs[0], 0.8], seed=1, max_steps=150)
    env.close()
    rows = len(rec.columns["time_s"])
    assert rec.track == "tracks/senato" and 10 < rows <= 150
    lap = client.save_lap(rec, method="python:test-recorder")
    assert lap.method == "python:test-recorder" and lap.track == "senato"
    assert lap.run == "" and not lap.completed
    # The statistics, recomputed here as docs/server.md says (row 0 carries no duration).
    c = rec.columns
    dt = np.diff(c["time_s"])
    s = lap.statistics
    assert s.speed_max_mps == pytest.approx(c["speed_mps"].max(), rel=1e-12)
    assert s.speed_avg_mps == pytest.approx((dt * c["speed_mps"][1:]).sum() / dt.sum(), rel=1e-9)
    assert s.sideslip_max_deg == pytest.approx(np.degrees(np.abs(c["sideslip_rad"])).max())
    assert s.yaw_error_max_deg == pytest.approx(
        np.degrees(np.abs(c["heading_error_rad"])).max())
    listed = client.list_laps(method="python:test-recorder")
    assert [l.name for l in listed] == [lap.name]
    full = client.get_lap(lap)
    assert len(full.trace["s_m"]) == rows and len(full.trace["offset_m"]) == rows
    assert np.array_equal(full.trace["x_m"], c["x_m"])
    # The server's offsets: |offset| stays within the track's width near the centreline here.
    assert s.offset_max_m == pytest.approx(full.trace["offset_m"][
        np.argmax(np.abs(full.trace["offset_m"]))])


def test_save_lap_refusals_name_the_field(client):
    env = RemoteEnv(client, track="senato")
    recorder = LapRecorder(env)
    env.reset(seed=1)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step([0.0, 0.7])
        recorder.add(obs, reward, info)
    env.close()
    rec = recorder.record()
    no_x = {k: v for k, v in rec.columns.items() if k != "x_m"}
    with pytest.raises(InvalidArgument) as e:
        client.save_lap(no_x, track="senato", method="python:x")
    assert e.value.fields == ["lap.trace.columns"]
    with pytest.raises(InvalidArgument) as e:
        client.save_lap(rec, method="x" * 65)
    assert e.value.fields == ["lap.method"]
    with pytest.raises(InvalidArgument) as e:
        client.save_lap(rec, method="python:x", end_reason="goal", lap_time_s=rec.lap_time_s)
    assert e.value.fields[0] in ("lap.lap_time_s", "lap.end_reason")
