"""Adapters of RemoteEnv and VectorRemoteEnv to Gymnasium and stable-baselines3, when installed.

Neither library is needed by driftlab (nor packaged by Debian bookworm); each adapter is built the
first time it is asked for, on the classes of the library then importable:

    import gymnasium, driftlab               # importing driftlab registers driftlab/Drift-v0
    env = gymnasium.make("driftlab/Drift-v0", client="127.0.0.1:50051", track="senato")
    venv = gymnasium.make_vec("driftlab/Drift-v0", num_envs=8, track="senato",
                              vectorization_mode="vector_entry_point")
    from driftlab.adapters import Sb3VecEnv  # a stable_baselines3 VecEnv
    vec = Sb3VecEnv(num_envs=8, track="senato")

GymnasiumEnv(env=None, render_mode=None, **RemoteEnv arguments): a gymnasium.Env over one
RemoteEnv. GymnasiumVectorEnv(num_envs=1, env=None, render_mode=None, **VectorRemoteEnv
arguments, autoreset_mode=None): a gymnasium.vector.VectorEnv over one VectorRemoteEnv (one server
session for all envs). metadata["autoreset_mode"] says how an ended env is reset:
NEXT_STEP (the default, Gymnasium 1.0's): the ending step returns its last observation, and the
next step the new episode's first, with reward 0 and terminated and truncated False, ignoring
that env's action; SAME_STEP (Gymnasium >= 1.1): the server resets it in the ending step, which
returns the new episode's observation, the last one in info["final_obs"][i] (also
info["final_observation"][i], Gymnasium 0.29) and that step's info in info["final_info"], each
with its "_key" mask. Sb3VecEnv(num_envs=1, env=None,
**VectorRemoteEnv arguments): a stable_baselines3 VecEnv over one VectorRemoteEnv, with
infos[i]["terminal_observation"] and infos[i]["TimeLimit.truncated"] when env i's episode ends.
All envs of a vector adapter share one session, so get_attr / set_attr / env_method act on the
shared VectorRemoteEnv and return one (the same) value per index asked for.

Asking for an adapter whose library is not importable raises ImportError naming it.
"""
from __future__ import annotations

import importlib
import inspect
from types import ModuleType
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Type, Union

import numpy as np

from driftlab.env import RemoteEnv, VectorRemoteEnv, autoreset_mode_name

ENV_ID = "driftlab/Drift-v0"
_FINAL_KEYS = ("final_observation", "_final_observation")  # VectorRemoteEnv's autoreset keys.

# (adapter, its base class) -> the class; the key holds the base, so a stand-in's class is never
# mistaken for a later one at the same address.
_classes: Dict[Tuple[str, type], type] = {}


def _module(name: str) -> Optional[ModuleType]:
    """The module `name`, or None when it is not importable."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


def _require(name: str, extra: str) -> ModuleType:
    mod = _module(name)
    if mod is None:
        raise ImportError(f"driftlab.adapters: {name} is not importable; install it "
                          f"(pip install 'driftlab[{extra}]') to use this adapter")
    return mod


def _box(space: Any, spaces: Optional[ModuleType]) -> Any:
    """`space` (driftlab's Box or gymnasium's) as a gymnasium.spaces.Box when gymnasium is
    importable (`spaces` its spaces module), else unchanged."""
    if spaces is None or isinstance(space, spaces.Box):
        return space
    box = spaces.Box(low=np.asarray(space.low, dtype=np.float64),
                     high=np.asarray(space.high, dtype=np.float64), dtype=np.float64)
    names = getattr(space, "names", None)
    if names is not None:
        box.names = list(names)
    return box


def _batched(space: Any, n: int, spaces: ModuleType) -> Any:
    """n copies of a Box, stacked: low and high [n, ...]."""
    return spaces.Box(low=np.tile(space.low, (n,) + (1,) * space.low.ndim),
                      high=np.tile(space.high, (n,) + (1,) * space.high.ndim), dtype=space.dtype)


def _seed(seed: Union[None, int, Sequence[int]], num_envs: int) -> Optional[int]:
    """The one seed of a VectorRemoteEnv reset (env i gets seed + i) for Gymnasium's vector seed
    (None, an int, or one int per env that must then be consecutive)."""
    if seed is None or isinstance(seed, (int, np.integer)):
        return None if seed is None else int(seed)
    seeds = [int(s) for s in seed]
    if len(seeds) != num_envs or seeds != list(range(seeds[0], seeds[0] + num_envs)):
        raise ValueError(f"driftlab vector envs seed env i with seed + i: a list of seeds must be "
                         f"{num_envs} consecutive ints, not {seeds}")
    return seeds[0]


def _with_masks(info: Dict[str, Any], mask: np.ndarray) -> Dict[str, Any]:
    """A VectorRemoteEnv info (per-env arrays, dicts of them) with Gymnasium's vector-info masks:
    "_key" beside every per-env array and every dict (nested dicts in turn)."""
    out: Dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_") or key in _FINAL_KEYS:
            continue
        if isinstance(value, dict):
            out[key], out["_" + key] = _with_masks(value, mask), mask
        elif isinstance(value, np.ndarray) and value.shape[:1] == mask.shape:
            out[key], out["_" + key] = value, mask
        else:
            out[key] = value
    return out


def _env_info(value: Any, i: int, n: int) -> Any:
    """Env i's part of a VectorRemoteEnv info value (per-env arrays indexed, dicts in turn)."""
    if isinstance(value, dict):
        return {k: _env_info(v, i, n) for k, v in value.items() if not k.startswith("_")}
    if isinstance(value, np.ndarray) and value.shape[:1] == (n,):
        v = value[i]
        return v.item() if isinstance(v, np.generic) else v
    return value


def _cached(name: str, base: type, build: Callable[[type], type]) -> type:
    key = (name, base)
    if key not in _classes:
        _classes[key] = build(base)
    return _classes[key]


# ----- Gymnasium --------------------------------------------------------------------------------

def gymnasium_env_class() -> type:
    """GymnasiumEnv: a gymnasium.Env subclass over one RemoteEnv (ImportError without
    gymnasium)."""
    gym = _require("gymnasium", "gymnasium")

    def build(base: type) -> type:
        class GymnasiumEnv(base):
            """gymnasium.Env over driftlab.RemoteEnv; env.unwrapped.remote is the RemoteEnv."""

            metadata: Dict[str, Any] = {"render_modes": []}

            def __init__(self, env: Optional[RemoteEnv] = None,
                         render_mode: Optional[str] = None, **kwargs: Any):
                if render_mode is not None:
                    raise ValueError(f"{ENV_ID} renders nothing (render_mode={render_mode!r})")
                self.render_mode = None
                self.remote = env if env is not None else RemoteEnv(**kwargs)
                self.observation_space = _box(self.remote.observation_space, gym.spaces)
                self.action_space = _box(self.remote.action_space, gym.spaces)

            def reset(self, *, seed: Optional[int] = None,
                      options: Optional[Dict[str, Any]] = None
                      ) -> Tuple[np.ndarray, Dict[str, Any]]:
                super().reset(seed=seed)
                return self.remote.reset(seed=seed, options=options)

            def step(self, action: Any
                     ) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
                return self.remote.step(action)

            def close(self) -> None:
                self.remote.close()

        return GymnasiumEnv

    return _cached("gymnasium_env", gym.Env, build)


def gymnasium_vector_env_class() -> type:
    """GymnasiumVectorEnv: a gymnasium.vector.VectorEnv subclass over one VectorRemoteEnv
    (ImportError without gymnasium)."""
    gym = _require("gymnasium", "gymnasium")
    vector = importlib.import_module("gymnasium.vector")
    autoreset = getattr(vector, "AutoresetMode", None)  # Gymnasium >= 1.1.

    def mode(name: str) -> Any:
        """metadata["autoreset_mode"] for "next-step" / "same-step": Gymnasium's enum, or
        without one (Gymnasium 1.0) its value."""
        value = {"next-step": "NextStep", "same-step": "SameStep"}[name]
        return autoreset(value) if autoreset is not None else value

    def build(base: type) -> type:
        class GymnasiumVectorEnv(base):
            """gymnasium.vector.VectorEnv over driftlab.VectorRemoteEnv; .remote is the
            VectorRemoteEnv. autoreset_mode: NEXT_STEP (default, Gymnasium 1.0's) or SAME_STEP
            (an AutoresetMode or its name; with env=, default that env's)."""

            metadata: Dict[str, Any] = {"render_modes": [], "autoreset_mode": mode("next-step")}

            def __init__(self, num_envs: int = 1, env: Optional[VectorRemoteEnv] = None,
                         render_mode: Optional[str] = None, autoreset_mode: Any = None,
                         **kwargs: Any):
                if render_mode is not None:
                    raise ValueError(f"{ENV_ID} renders nothing (render_mode={render_mode!r})")
                self.render_mode = None
                if env is not None:
                    name = env.autoreset_mode
                    if autoreset_mode is not None and autoreset_mode_name(autoreset_mode) != name:
                        raise ValueError(
                            f"env= resets {name}, but autoreset_mode is "
                            f"{autoreset_mode_name(autoreset_mode)}: make it with "
                            f"VectorRemoteEnv(..., autoreset_mode="
                            f"{autoreset_mode_name(autoreset_mode)!r})")
                    self.remote = env
                else:
                    name = autoreset_mode_name(
                        "next-step" if autoreset_mode is None else autoreset_mode)
                    self.remote = VectorRemoteEnv(num_envs, autoreset_mode=name, **kwargs)
                self.metadata = {**type(self).metadata, "autoreset_mode": mode(name)}
                self.num_envs = self.remote.num_envs
                self.single_observation_space = _box(self.remote.single_observation_space,
                                                     gym.spaces)
                self.single_action_space = _box(self.remote.single_action_space, gym.spaces)
                self.observation_space = _batched(self.single_observation_space,
                                                  self.num_envs, gym.spaces)
                self.action_space = _batched(self.single_action_space, self.num_envs,
                                             gym.spaces)
                self.closed = False

            def reset(self, *, seed: Union[None, int, Sequence[int]] = None,
                      options: Optional[Dict[str, Any]] = None
                      ) -> Tuple[np.ndarray, Dict[str, Any]]:
                """Resets every env, env i with seed + i (a list of seeds: consecutive)."""
                first = _seed(seed, self.num_envs)
                try:
                    super().reset(seed=first)
                except NotImplementedError:  # A base whose reset is abstract.
                    pass
                return self.remote.reset(seed=first, options=options)

            def step(self, actions: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray, Dict[str, Any]]:
                obs, rewards, terminated, truncated, info = self.remote.step(actions)
                out = _with_masks(info, np.ones(self.num_envs, dtype=bool))
                if "final_observation" in info:
                    ended = np.asarray(info["_final_observation"], dtype=bool)
                    final = info["final_observation"]
                    out["final_obs"], out["_final_obs"] = final, ended
                    out["final_observation"], out["_final_observation"] = final, ended
                    out["final_info"], out["_final_info"] = _with_masks(info, ended), ended
                return obs, rewards, terminated, truncated, out

            def close_extras(self, **kwargs: Any) -> None:
                self.remote.close()

            def close(self, **kwargs: Any) -> None:
                if not self.closed:
                    self.close_extras(**kwargs)
                    self.closed = True

        return GymnasiumVectorEnv

    return _cached("gymnasium_vector_env", vector.VectorEnv, build)


def make_gymnasium_env(**kwargs: Any) -> Any:
    """The entry point of driftlab/Drift-v0: GymnasiumEnv(**kwargs)."""
    return gymnasium_env_class()(**kwargs)


def make_gymnasium_vector_env(num_envs: int = 1, **kwargs: Any) -> Any:
    """The vector entry point of driftlab/Drift-v0: GymnasiumVectorEnv(num_envs, **kwargs)."""
    return gymnasium_vector_env_class()(num_envs=num_envs, **kwargs)


def register_gymnasium() -> bool:
    """Registers driftlab/Drift-v0 (and its vector entry point, where gymnasium.register takes
    one) with gymnasium; False when gymnasium is not importable. Idempotent; `import driftlab`
    calls it."""
    gym = _module("gymnasium")
    if gym is None:
        return False
    if ENV_ID in getattr(gym, "registry", {}):
        return True
    kwargs: Dict[str, Any] = {"id": ENV_ID, "entry_point": "driftlab.adapters:make_gymnasium_env"}
    try:
        params = inspect.signature(gym.register).parameters
    except (TypeError, ValueError):
        params = {}
    if "vector_entry_point" in params:
        kwargs["vector_entry_point"] = "driftlab.adapters:make_gymnasium_vector_env"
    gym.register(**kwargs)
    return True


# ----- stable-baselines3 ------------------------------------------------------------------------

def sb3_vec_env_class() -> type:
    """Sb3VecEnv: a stable_baselines3.common.vec_env.VecEnv subclass over one VectorRemoteEnv
    (ImportError without stable-baselines3)."""
    vec_env = _require("stable_baselines3.common.vec_env", "sb3")
    spaces = getattr(_module("gymnasium"), "spaces", None)

    def build(base: type) -> type:
        class Sb3VecEnv(base):
            """stable-baselines3 VecEnv over driftlab.VectorRemoteEnv; .remote is the
            VectorRemoteEnv. Rewards are float32 and dones bool, as DummyVecEnv's."""

            def __init__(self, num_envs: int = 1, env: Optional[VectorRemoteEnv] = None,
                         **kwargs: Any):
                if env is not None and env.autoreset_mode != "same-step":
                    raise ValueError("Sb3VecEnv needs a same-step VectorRemoteEnv (SB3 resets "
                                     f"in the ending step); env= resets {env.autoreset_mode}")
                if autoreset_mode_name(kwargs.pop("autoreset_mode", "same-step")) != "same-step":
                    raise ValueError("Sb3VecEnv resets in the ending step (SB3's convention): "
                                     "autoreset_mode must be same-step")
                self.remote = env if env is not None else VectorRemoteEnv(num_envs, **kwargs)
                self._actions: Optional[np.ndarray] = None
                self._next_seed: Optional[int] = None
                self._next_options: Optional[Dict[str, Any]] = None
                super().__init__(self.remote.num_envs,
                                 _box(self.remote.single_observation_space, spaces),
                                 _box(self.remote.single_action_space, spaces))

            def _indices(self, indices: Union[None, int, Sequence[int]]) -> List[int]:
                if indices is None:
                    return list(range(self.num_envs))
                if isinstance(indices, (int, np.integer)):
                    return [int(indices)]
                return [int(i) for i in indices]

            def seed(self, seed: Optional[int] = None) -> List[Optional[int]]:
                """The seeds of the next reset: env i gets seed + i (SB3's convention)."""
                if seed is None:
                    seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
                self._next_seed = int(seed)
                self._seeds = [self._next_seed + i for i in range(self.num_envs)]
                return list(self._seeds)

            def set_options(self, options: Union[None, Dict[str, Any], List[Dict]] = None
                            ) -> None:
                """Options of the next reset (one dict for all envs: they share a session)."""
                if isinstance(options, list):
                    options = options[0] if options else None
                self._next_options = options or None
                self._options = [dict(options or {}) for _ in range(self.num_envs)]

            def reset(self) -> np.ndarray:
                obs, _ = self.remote.reset(seed=self._next_seed, options=self._next_options)
                self._next_seed = self._next_options = None
                self._seeds = [None] * self.num_envs
                self._options = [{} for _ in range(self.num_envs)]
                self.reset_infos = [{} for _ in range(self.num_envs)]
                return obs

            def step_async(self, actions: np.ndarray) -> None:
                self._actions = np.asarray(actions, dtype=np.float64)

            def step_wait(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray,
                                         List[Dict[str, Any]]]:
                if self._actions is None:
                    raise RuntimeError("step_wait without step_async")
                actions, self._actions = self._actions, None
                obs, rewards, terminated, truncated, info = self.remote.step(actions)
                dones = np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
                infos: List[Dict[str, Any]] = []
                n = self.num_envs
                for i in range(n):
                    one: Dict[str, Any] = {k: _env_info(v, i, n) for k, v in info.items()
                                           if not k.startswith("_") and k not in _FINAL_KEYS}
                    if dones[i]:
                        one["terminal_observation"] = info["final_observation"][i]
                        one["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                    infos.append(one)
                return obs, np.asarray(rewards, dtype=np.float32), dones, infos

            def close(self) -> None:
                self.remote.close()

            def get_attr(self, attr_name: str,
                         indices: Union[None, int, Sequence[int]] = None) -> List[Any]:
                if attr_name == "render_mode" and not hasattr(self.remote, attr_name):
                    value = None
                else:
                    value = getattr(self.remote, attr_name)
                return [value for _ in self._indices(indices)]

            def set_attr(self, attr_name: str, value: Any,
                         indices: Union[None, int, Sequence[int]] = None) -> None:
                setattr(self.remote, attr_name, value)

            def env_method(self, method_name: str, *method_args: Any,
                           indices: Union[None, int, Sequence[int]] = None,
                           **method_kwargs: Any) -> List[Any]:
                """Calls the shared VectorRemoteEnv's method once; its result per index."""
                result = getattr(self.remote, method_name)(*method_args, **method_kwargs)
                return [result for _ in self._indices(indices)]

            def env_is_wrapped(self, wrapper_class: Type,
                               indices: Union[None, int, Sequence[int]] = None) -> List[bool]:
                return [False for _ in self._indices(indices)]

            def get_images(self) -> List[None]:
                return [None for _ in range(self.num_envs)]

        return Sb3VecEnv

    return _cached("sb3_vec_env", vec_env.VecEnv, build)


_LAZY = {"GymnasiumEnv": gymnasium_env_class, "GymnasiumVectorEnv": gymnasium_vector_env_class,
         "Sb3VecEnv": sb3_vec_env_class}


def __getattr__(name: str) -> type:
    """GymnasiumEnv, GymnasiumVectorEnv and Sb3VecEnv, built on first use (PEP 562)."""
    if name in _LAZY:
        return _LAZY[name]()
    raise AttributeError(f"module 'driftlab.adapters' has no attribute {name!r}")
