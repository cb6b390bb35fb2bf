"""Local stand-ins of the interfaces driftlab.adapters targets, as their documentation states
them, for machines without gymnasium or stable-baselines3 (Debian bookworm packages neither):

- gymnasium (1.x): spaces.Box; Env (np_random seeded by reset(seed=), reset -> (obs, info),
  step -> (obs, reward, terminated, truncated, info)); register / registry / make / make_vec
  (entry points "module:attr", kwargs passed through); vector.VectorEnv (num_envs, single_ and
  batched spaces, close -> close_extras), vector.AutoresetMode.
- stable_baselines3.common.vec_env (2.x): the abstract VecEnv base (reset -> obs, step_async /
  step_wait -> (obs, rewards, dones, infos), get_attr / set_attr / env_method / env_is_wrapped /
  close abstract; step, seed, set_options given), whose __init__ asks get_attr("render_mode").

install(monkeypatch) puts them in sys.modules for one test.
"""
import abc
import enum
import importlib
import sys
import types

import numpy as np


def _gymnasium():
    gym = types.ModuleType("gymnasium")
    spaces = types.ModuleType("gymnasium.spaces")
    vector = types.ModuleType("gymnasium.vector")

    class Box:
        def __init__(self, low, high, shape=None, dtype=np.float32, seed=None):
            self.dtype = np.dtype(dtype)
            self.low = np.asarray(low, dtype=self.dtype)
            self.high = np.asarray(high, dtype=self.dtype)
            self.shape = self.low.shape
            self.np_random = np.random.default_rng(seed)

        def sample(self):
            return self.np_random.uniform(self.low, self.high).astype(self.dtype)

        def contains(self, x):
            x = np.asarray(x)
            return (x.shape == self.shape and np.can_cast(x.dtype, self.dtype)
                    and bool(np.all(x >= self.low) and np.all(x <= self.high)))

    class Env:
        metadata = {"render_modes": []}
        render_mode = None
        spec = None
        _np_random = None

        @property
        def np_random(self):
            if self._np_random is None:
                self._np_random = np.random.default_rng()
            return self._np_random

        def reset(self, *, seed=None, options=None):
            if seed is not None:
                self._np_random = np.random.default_rng(seed)

        def step(self, action):
            raise NotImplementedError

        def close(self):
            pass

        @property
        def unwrapped(self):
            return self

    class AutoresetMode(enum.Enum):
        NEXT_STEP = "NextStep"
        SAME_STEP = "SameStep"
        DISABLED = "Disabled"

    class VectorEnv:
        metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        num_envs = None
        single_observation_space = single_action_space = None
        observation_space = action_space = None
        closed = False
        _np_random = None

        def reset(self, *, seed=None, options=None):
            if seed is not None:
                self._np_random = np.random.default_rng(seed)

        def step(self, actions):
            raise NotImplementedError

        def close_extras(self, **kwargs):
            pass

        def close(self, **kwargs):
            if self.closed:
                return
            self.close_extras(**kwargs)
            self.closed = True

    registry = {}

    def register(id, entry_point=None, vector_entry_point=None, **kwargs):
        registry[id] = types.SimpleNamespace(id=id, entry_point=entry_point,
                                             vector_entry_point=vector_entry_point,
                                             kwargs=kwargs)

    def _load(name):
        mod, attr = name.split(":")
        return getattr(importlib.import_module(mod), attr)

    def make(id, **kwargs):
        spec = registry[id]
        env = _load(spec.entry_point)(**{**spec.kwargs, **kwargs})
        env.spec = spec
        return env

    def make_vec(id, num_envs=1, vectorization_mode="vector_entry_point", **kwargs):
        assert vectorization_mode == "vector_entry_point"
        spec = registry[id]
        return _load(spec.vector_entry_point)(num_envs=num_envs, **{**spec.kwargs, **kwargs})

    spaces.Box = Box
    vector.VectorEnv, vector.AutoresetMode = VectorEnv, AutoresetMode
    gym.Env, gym.spaces, gym.vector = Env, spaces, vector
    gym.register, gym.registry, gym.make, gym.make_vec = register, registry, make, make_vec
    return {"gymnasium": gym, "gymnasium.spaces": spaces, "gymnasium.vector": vector}


def _sb3():
    sb3 = types.ModuleType("stable_baselines3")
    common = types.ModuleType("stable_baselines3.common")
    vec_env = types.ModuleType("stable_baselines3.common.vec_env")

    class VecEnv(abc.ABC):
        def __init__(self, num_envs, observation_space, action_space):
            self.num_envs = num_envs
            self.observation_space = observation_space
            self.action_space = action_space
            self.reset_infos = [{} for _ in range(num_envs)]
            self._seeds = [None for _ in range(num_envs)]
            self._options = [{} for _ in range(num_envs)]
            render_modes = self.get_attr("render_mode")  # AttributeError if not defined.
            self.render_mode = render_modes[0]

        @abc.abstractmethod
        def reset(self):
            ...

        @abc.abstractmethod
        def step_async(self, actions):
            ...

        @abc.abstractmethod
        def step_wait(self):
            ...

        @abc.abstractmethod
        def close(self):
            ...

        @abc.abstractmethod
        def get_attr(self, attr_name, indices=None):
            ...

        @abc.abstractmethod
        def set_attr(self, attr_name, value, indices=None):
            ...

        @abc.abstractmethod
        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            ...

        @abc.abstractmethod
        def env_is_wrapped(self, wrapper_class, indices=None):
            ...

        def step(self, actions):
            self.step_async(actions)
            return self.step_wait()

        def seed(self, seed=None):
            if seed is None:
                seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
            self._seeds = [seed + idx for idx in range(self.num_envs)]
            return self._seeds

    vec_env.VecEnv = VecEnv
    sb3.common, common.vec_env = common, vec_env
    return {"stable_baselines3": sb3, "stable_baselines3.common": common,
            "stable_baselines3.common.vec_env": vec_env}


def install(monkeypatch, gymnasium=True, sb3=True):
    """Puts the stand-ins in sys.modules (a library left out is made not importable)."""
    for name, mod in (_gymnasium() if gymnasium else {"gymnasium": None}).items():
        monkeypatch.setitem(sys.modules, name, mod)
    for name, mod in (_sb3() if sb3 else {"stable_baselines3": None}).items():
        monkeypatch.setitem(sys.modules, name, mod)
