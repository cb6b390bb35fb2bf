"""The simulator as a Gymnasium-style environment, stepped remotely on a driftlab server.

RemoteEnv follows the Gymnasium API (reset(seed, options) -> (obs, info); step(action) ->
(obs, reward, terminated, truncated, info)) and works without gymnasium; when gymnasium is
installed it is a gymnasium.Env and its spaces are gymnasium.spaces.Box. VectorRemoteEnv steps
num_envs environments in one call (auto-reset, like Gymnasium's vector envs).
"""
import numpy as np

from driftlab._stubs import pb
from driftlab.client import Client, _track

try:  # Optional.
    import gymnasium as _gym
except ImportError:  # pragma: no cover - depends on the machine
    _gym = None

END_REASONS = {pb.END_REASON_NONE: "none", pb.END_REASON_COLLISION: "collision",
               pb.END_REASON_ROLLOVER: "rollover", pb.END_REASON_U_TURN: "u_turn",
               pb.END_REASON_GOAL: "goal", pb.END_REASON_MAX_STEPS: "max_steps"}


class Box:
    """A box space with per-element bounds: low, high, shape, dtype, names; sample, contains."""

    def __init__(self, low, high, names=(), dtype=np.float64, seed=None):
        self.low = np.asarray(low, dtype=dtype)
        self.high = np.asarray(high, dtype=dtype)
        self.shape = self.low.shape
        self.dtype = np.dtype(dtype)
        self.names = list(names)
        self._rng = np.random.default_rng(seed)

    def seed(self, seed=None):
        self._rng = np.random.default_rng(seed)

    def sample(self):
        return self._rng.uniform(self.low, self.high).astype(self.dtype)

    def contains(self, x):
        x = np.asarray(x)
        return x.shape == self.shape and bool(np.all(x >= self.low) and np.all(x <= self.high))

    def __repr__(self):
        return f"Box({self.low.tolist()}, {self.high.tolist()}, shape={self.shape})"


def _space(spec, batch=None):
    low, high = np.asarray(spec.low), np.asarray(spec.high)
    if batch is not None:
        low, high = np.tile(low, (batch, 1)), np.tile(high, (batch, 1))
    if _gym is not None:
        return _gym.spaces.Box(low=low, high=high, dtype=np.float64)
    return Box(low, high, names=spec.names)


def _varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _packed_doubles(buf, fields):
    """{field number: float64 array} of packed repeated double fields at the top level of a
    serialized message, read straight from the wire bytes (numpy.asarray over a protobuf
    repeated field costs ~0.2 us per element; this is a memory copy)."""
    chunks = {f: [] for f in fields}
    i, n = 0, len(buf)
    while i < n:
        tag, i = _varint(buf, i)
        field, wire = tag >> 3, tag & 7
        if wire == 2:
            length, i = _varint(buf, i)
            if field in chunks:
                chunks[field].append(np.frombuffer(buf, dtype="<f8", count=length // 8, offset=i))
            i += length
        elif wire == 0:
            _, i = _varint(buf, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"unexpected wire type {wire} in a StepResponse")
    return {f: (np.concatenate(c) if len(c) > 1 else (c[0].copy() if c else np.zeros(0)))
            for f, c in chunks.items()}


class _Session:
    """One server session; closes itself."""

    def __init__(self, client, track, num_envs, reference_plan_id, preset, seed, max_steps,
                 randomise, action_latency, auto_reset, classical_env=False, random_start=False):
        self.client = client if isinstance(client, Client) else Client(client)
        req = pb.CreateSessionRequest(track=_track(track), num_envs=num_envs,
                                      reference_plan_id=reference_plan_id, preset=preset,
                                      seed=seed, max_steps=max_steps, randomise=randomise,
                                      action_latency=action_latency, auto_reset=auto_reset,
                                      classical_env=classical_env, random_start=random_start)
        self.spec = self.client.call(self.client.sim.CreateSession, req)
        self.id = self.spec.session_id
        self.obs_dim = len(self.spec.observation_spec.low)
        self._step = pb.StepRequest(session_id=self.id)
        # Step returns the raw bytes: observations are decoded with numpy (_packed_doubles).
        self._raw_step = self.client.channel.unary_unary(
            "/driftlab.v1.Sim/Step", request_serializer=pb.StepRequest.SerializeToString,
            response_deserializer=lambda b: b)
        self.closed = False

    def reset(self, seed=None):
        req = pb.ResetRequest(session_id=self.id)
        if seed is not None:
            req.seed = int(seed)
        r = self.client.call(self.client.sim.Reset, req)
        return np.asarray(r.observations, dtype=np.float64).reshape(-1, self.obs_dim)

    def step(self, actions):
        """(StepResponse, observations float64 [n * obs_dim], final_observations)."""
        del self._step.actions[:]
        self._step.actions.extend(np.asarray(actions, dtype=np.float64).tolist())
        raw = self.client.call(self._raw_step, self._step)
        arrays = _packed_doubles(raw, (1, 11))
        return pb.StepResponse.FromString(raw), arrays[1], arrays[11]

    def close(self):
        if not self.closed:
            self.closed = True
            try:
                self.client.call(self.client.sim.CloseSession,
                                 pb.CloseSessionRequest(session_id=self.id))
            except Exception:  # Already expired or the server is gone: nothing to release.
                pass


def _info(r, i):
    return {"end_reason": END_REASONS.get(r.end_reasons[i], "none"),
            "lap_time_s": r.lap_time_s[i], "progress_m": r.progress_m[i],
            "speed_mps": r.speed_mps[i], "sideslip_rad": r.sideslip_rad[i], "time_s": r.time_s[i]}


class RemoteEnv(_gym.Env if _gym is not None else object):
    """One drift environment on the server.

    client: a Client or "host:port". track: a built-in name or ('name', csv_text).
    reference_plan_id: a stored plan as reference (0: the centreline with a speed profile).
    preset: the env configuration of a training preset (default mlt-tgrl's).
    max_steps: truncation limit (0: the server's, 3x the reference time + 10 s).
    classical_env: throttle in [0, 1] and no action smoothing (for scripted controllers).
    random_start: start episodes at a point drawn from the seed (closed tracks), as the trainer.
    """

    metadata = {"render_modes": []}

    def __init__(self, client=None, track="senato", reference_plan_id=0, preset="", seed=0,
                 max_steps=0, randomise=False, action_latency=False, classical_env=False,
                 random_start=False):
        self._s = _Session(client or Client(), track, 1, reference_plan_id, preset, seed,
                           max_steps, randomise, action_latency, auto_reset=False,
                           classical_env=classical_env, random_start=random_start)
        self.observation_space = _space(self._s.spec.observation_spec)
        self.action_space = _space(self._s.spec.action_spec)
        self.control_period_s = self._s.spec.control_period_s
        self.reference_lap_time_s = self._s.spec.reference_lap_time_s
        self.track_length_m = self._s.spec.track_length_m

    @property
    def session_id(self):
        return self._s.id

    def reset(self, *, seed=None, options=None):
        """Starts an episode; a seed makes it reproducible (friction, mass, start)."""
        obs = self._s.reset(seed)[0]
        return obs, {"session_id": self._s.id}

    def step(self, action):
        r, obs, _ = self._s.step(np.asarray(action, dtype=np.float64).reshape(-1))
        return obs, float(r.rewards[0]), bool(r.terminated[0]), bool(r.truncated[0]), _info(r, 0)

    def close(self):
        self._s.close()

    def __del__(self):
        try:
            self._s.close()
        except Exception:
            pass


class VectorRemoteEnv:
    """num_envs environments stepped together by one call, each reset automatically when its
    episode ends (the returned observation is then the new episode's; the last one is in
    info["final_observation"][i], with info["_final_observation"][i] True)."""

    def __init__(self, num_envs, client=None, track="senato", reference_plan_id=0, preset="",
                 seed=0, max_steps=0, randomise=False, action_latency=False, random_start=False):
        self.num_envs = num_envs
        self._s = _Session(client or Client(), track, num_envs, reference_plan_id, preset, seed,
                           max_steps, randomise, action_latency, auto_reset=True,
                           random_start=random_start)
        self.single_observation_space = _space(self._s.spec.observation_spec)
        self.single_action_space = _space(self._s.spec.action_spec)
        self.observation_space = _space(self._s.spec.observation_spec, num_envs)
        self.action_space = _space(self._s.spec.action_spec, num_envs)

    def reset(self, *, seed=None, options=None):
        return self._s.reset(seed), {}

    def step(self, actions):
        r, flat, final_flat = self._s.step(np.asarray(actions, dtype=np.float64).reshape(-1))
        n, d = self.num_envs, self._s.obs_dim
        obs = flat.reshape(n, d)
        terminated = np.asarray(r.terminated, dtype=bool)
        truncated = np.asarray(r.truncated, dtype=bool)
        ended = terminated | truncated
        info = {"end_reason": np.array([END_REASONS.get(e, "none") for e in r.end_reasons]),
                "lap_time_s": np.asarray(r.lap_time_s), "progress_m": np.asarray(r.progress_m),
                "speed_mps": np.asarray(r.speed_mps)}
        if ended.any():
            finals = final_flat.reshape(-1, d)
            final = np.empty(n, dtype=object)
            for k, i in enumerate(np.flatnonzero(ended)):
                final[i] = finals[k]
            info["final_observation"] = final
            info["_final_observation"] = ended
        return obs, np.asarray(r.rewards, dtype=np.float64), terminated, truncated, info

    def close(self):
        self._s.close()
