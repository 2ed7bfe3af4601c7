"""PPO from stable-baselines3 on the public interface alone, with env kwargs: ``gymnasium.make_vec``
through the public bridge :class:`~interferometer_gym.integrations.sb3.GymnasiumVecEnv` (``PPOConfig.vec_env =
"make_vec"``, the default) or SB3's ``make_vec_env`` over ``gymnasium.make`` (``"make_vec_env"``).

``gamma = 1``: the undiscounted return telescopes to ``Tr Cov_0 - Tr Cov_N``, the quantity the
episode should minimise at its end. The trained SB3 policy is kept inside a :class:`PPOAgent`,
saved with the common mechanism (its ``state_dict`` as arrays, its architecture in the metadata).
The same training runs on the resource envs (docs/design.md §17), whose return telescopes to ``M_0 - M_N``
(``M`` the log posterior spread) and whose episodes end on their budget (``baselines.resource_learning``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import DiagGaussianDistribution, StateDependentNoiseDistribution
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecMonitor

import interferometer_gym
from interferometer_gym.envs.resource_config import ResourceConfig
from interferometer_gym.families import EVALUATION_SEED
from interferometer_gym.integrations.sb3 import GymnasiumVecEnv
from interferometer_gym.learned.dense import dense_into
from interferometer_gym.learned.torch_threads import torch_threads
from interferometer_gym.validation import check_bool, check_choice, check_float, check_positive_int

from .agents import Agent, check_public_inputs, env_metadata, observation_dim, restore_rng, rng_state_array
from .cem import check_training_seed

__all__ = ["VEC_ENVS", "GaussianNetwork", "PPOAgent", "PPOConfig", "QlossCallback", "episode_figure", "train_ppo"]

#: How PPO sees the env, through env kwargs alone (``reward=``, ``observation=``, ``action=``, ``truth_margin=``),
#: as any user of the registered envs trains: ``make_vec`` = the native vector env as a user makes it,
#: ``gymnasium.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", autoreset_mode="SameStep",
#: **env_kwargs)``, through the public :class:`~interferometer_gym.integrations.sb3.GymnasiumVecEnv` (one
#: batched filter call per step); ``make_vec_env`` = SB3's ``make_vec_env(lambda: gymnasium.make(env_id,
#: **env_kwargs))`` (several times slower).
VEC_ENVS = ("make_vec", "make_vec_env")


class PPOAgent(Agent):
    """A trained SB3 actor-critic (Gaussian) policy.

    ``stochastic=True`` (the default for trained agents, recorded in the metadata): the agent always
    samples its actions, ``clip(mean + std * noise, -1, 1)`` with noise from its own generator
    (seeded by ``seed``, state saved with the agent), also when called with ``deterministic=True``:
    the randomness is part of the strategy PPO learned (diverse controls resolve the four-arm
    device's ambiguous posteriors), and its mean action alone is a much weaker, untrained policy.
    ``stochastic=False`` gives SB3's behaviour (``deterministic=True`` acts with the mean).
    """

    name = "ppo"
    may_be_infinite = ("observation_low", "observation_high")  # the envs' observation space is unbounded

    def __init__(self, policy: ActorCriticPolicy, metadata: dict[str, Any], stochastic: bool | None = None):
        self.policy = policy.to("cpu")
        self.policy.set_training_mode(False)
        self.network = GaussianNetwork(policy)
        check_public_inputs(metadata)
        stochastic = check_bool("stochastic", metadata.get("stochastic", True) if stochastic is None else stochastic)
        meta = {"net_arch": list(metadata.get("net_arch", [])), **metadata, "stochastic": stochastic}
        super().__init__(int(metadata["obs_dim"]), policy.action_space.shape[0], meta)
        self.stochastic = stochastic
        self.rng = np.random.default_rng(self.metadata.get("seed"))

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        noise = None if deterministic and not self.stochastic else \
            self.rng.standard_normal((obs.shape[0], self.action_dim))
        return self.network.actions(obs, noise)

    def arrays(self) -> dict[str, np.ndarray]:
        state = {f"policy.{k}": v.detach().cpu().numpy() for k, v in self.policy.state_dict().items()}
        space = self.policy.observation_space
        return {"observation_low": space.low, "observation_high": space.high, "rng_state": rng_state_array(self.rng),
                **state}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> PPOAgent:
        obs_space = spaces.Box(arrays["observation_low"], arrays["observation_high"], dtype=np.float32)
        action_space = spaces.Box(-1.0, 1.0, (int(metadata["action_dim"]),), dtype=np.float32)
        with torch_threads(1):  # no OpenMP workers left spinning beside the compiled actor's first probes
            policy = ActorCriticPolicy(obs_space, action_space, lambda _: 0.0, net_arch=list(metadata["net_arch"]),
                                       use_sde=bool(metadata.get("use_sde", False)))
            prefix = "policy."
            policy.load_state_dict({k[len(prefix):]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
                                    if k.startswith(prefix)})
            agent = cls(policy, metadata)
        restore_rng(agent.rng, arrays["rng_state"])
        return agent


class GaussianNetwork:
    """The actor of an SB3 ``ActorCriticPolicy`` (``MlpPolicy``: Linear + Tanh layers, a Gaussian action
    distribution, plain or gSDE) as a compiled float64 forward pass: ``network(inputs) -> (mean, std)``.

    Float64 makes the float32 action independent of the CPU: torch's float32 kernels round differently
    on AVX-512 and AVX2, and one flipped last bit can change a whole episode (docs/agents.md). Its sums
    and ``tanh`` round differently from torch's float64 kernels (by at most 4e-15 on the shipped agent's
    means, of size up to 5), far below float32's resolution: on 38,400 actions of the shipped agent's
    episodes the float32 actions are those of a float64 torch copy of the policy, every one. It saves
    torch's per-call overhead (about 200 microseconds per probe).
    """

    def __init__(self, policy: ActorCriticPolicy):
        if not isinstance(policy.features_extractor, FlattenExtractor):
            raise TypeError(f"expected SB3's FlattenExtractor, got {type(policy.features_extractor).__name__}")
        layers = list(policy.mlp_extractor.policy_net)
        if len(layers) % 2 or not all(isinstance(linear, torch.nn.Linear) and isinstance(tanh, torch.nn.Tanh)
                                      for linear, tanh in zip(layers[::2], layers[1::2], strict=True)):
            raise TypeError(f"expected a policy network of Linear + Tanh layers, got {layers}")
        self.weights = tuple(_float64(layer.weight.T) for layer in layers[::2])
        self.biases = tuple(_float64(layer.bias) for layer in layers[::2])
        self.mean_weights, self.mean_bias = _float64(policy.action_net.weight.T), _float64(policy.action_net.bias)
        dist = policy.action_dist
        with torch.no_grad():  # the constant parts as torch computes them in float64
            log_std = policy.log_std.detach().double()
            if isinstance(dist, StateDependentNoiseDistribution):
                if dist.use_expln or dist.bijector is not None:
                    raise TypeError("gSDE with use_expln or squash_output is not supported")
                self.state_dependent, self.epsilon = True, float(dist.epsilon)
                self.std = _float64(dist.get_std(log_std) ** 2)  # variance = latent**2 @ this
            elif isinstance(dist, DiagGaussianDistribution):
                self.state_dependent, self.epsilon = False, 0.0
                self.std = _float64(torch.exp(log_std))[None]
            else:
                raise TypeError(f"expected a Gaussian action distribution, got {type(dist).__name__}")

    def __call__(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means and standard deviations ``(n, k)`` of the actions for network inputs ``(n, d)``."""
        mean, std, _ = self._run(inputs, None)
        return mean, std

    def actions(self, inputs: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        """``clip(mean + std * noise, -1, 1)`` for network inputs ``(n, d)`` and noise ``(n, k)`` (``None``: the
        clipped means)."""
        return self._run(inputs, noise)[2]

    def _run(self, inputs: np.ndarray, noise: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows = np.ascontiguousarray(inputs, dtype=np.float64)
        mean, std, out = np.empty((3, rows.shape[0], self.mean_bias.size))
        _gaussian_actor(rows, self.weights, self.biases, self.mean_weights, self.mean_bias, self.state_dependent,
                        self.std, self.epsilon, mean if noise is None else noise, noise is not None, mean, std, out)
        return mean, std, out


def _float64(tensor: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(tensor.detach().cpu().numpy(), dtype=np.float64)


@numba.njit(cache=True)
def _gaussian_actor(inputs: np.ndarray, weights: tuple[np.ndarray, ...], biases: tuple[np.ndarray, ...],
                    mean_weights: np.ndarray, mean_bias: np.ndarray, state_dependent: bool, std_param: np.ndarray,
                    epsilon: float, noise: np.ndarray, sample: bool, mean: np.ndarray, std: np.ndarray,
                    out: np.ndarray) -> None:
    """SB3's actor row by row: ``latent = tanh(... tanh(x W_1 + b_1) ...)``, ``mean = latent W + b`` and the
    standard deviation ``sqrt(latent**2 @ std_param + epsilon)`` (gSDE) or ``std_param[0]`` (plain); ``out`` the
    action ``clip(mean + std * noise, -1, 1)`` (``sample``) or ``clip(mean, -1, 1)``."""
    for r in range(inputs.shape[0]):
        latent = inputs[r]
        for layer in range(len(weights)):
            units = np.empty(biases[layer].size)
            dense_into(latent, weights[layer], biases[layer], units)
            latent = np.tanh(units)
        dense_into(latent, mean_weights, mean_bias, mean[r])
        if state_dependent:
            dense_into(latent * latent, std_param, np.full(std.shape[1], epsilon), std[r])
            std[r] = np.sqrt(std[r])
        else:
            std[r] = std_param[0]
        for c in range(out.shape[1]):
            action = mean[r, c] + std[r, c] * noise[r, c] if sample else mean[r, c]
            out[r, c] = min(max(action, -1.0), 1.0) if action == action else action  # np.clip (NaN stays NaN)


@dataclass
class PPOConfig:
    """PPO hyperparameters (SB3 defaults except ``gamma = 1`` and rollouts of whole episodes)."""

    num_envs: int = 16
    n_steps: int = 100  # one 100-probe episode per env and rollout
    batch_size: int = 400
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 1.0
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    log_std_init: float = 0.0  # SB3's initial log standard deviation of the Gaussian policy
    use_sde: bool = False  # generalised state-dependent exploration, noise drawn once per rollout (see below)
    total_timesteps: int = 200_000
    torch_threads: int = 1  # the networks are tiny: extra threads only contend with the env's kernels
    vec_env: str = "make_vec"  # see VEC_ENVS

    def validate(self) -> None:
        """``TypeError``/``ValueError`` naming the first bad field."""
        for name in ("num_envs", "n_steps", "batch_size", "n_epochs", "total_timesteps", "torch_threads"):
            check_positive_int(f"PPO {name}", getattr(self, name))
        check_float("learning_rate", self.learning_rate, low=0.0, low_open=True)
        check_float("gamma", self.gamma, 0.0, 1.0)
        check_float("gae_lambda", self.gae_lambda, 0.0, 1.0)
        check_float("ent_coef", self.ent_coef, low=0.0)
        check_float("log_std_init", self.log_std_init)
        check_bool("use_sde", self.use_sde)
        if not isinstance(self.net_arch, (list, tuple)) or not self.net_arch:
            raise TypeError(f"net_arch must be a non-empty list of layer widths, got {self.net_arch!r}")
        for width in self.net_arch:
            check_positive_int("net_arch layer width", width)
        check_choice("vec_env", self.vec_env, VEC_ENVS)


def episode_figure(env: Any) -> tuple[str, str, Callable[[float], float]]:
    """What :class:`QlossCallback` records of ``env``'s episodes: ``(info key of the final loss, the figure's name,
    the figure of the mean final loss)``. A probe-count env: the final Qloss and ``N Qloss / bound``
    (``qloss_over_bound``, the leaderboard's figure at the episode length ``N``: 1 is the quantum Cramér-Rao bound);
    a resource env: the final squared error and ``RMSE x N_total / pi`` (``rmse_over_heisenberg``, 1 at the
    pi-corrected Heisenberg limit of its budget)."""
    inner = env.unwrapped
    if isinstance(getattr(inner, "config", None), ResourceConfig):
        heisenberg = float(inner.limits(inner.engine.budget)["heisenberg"])
        return "squared_error", "rmse_over_heisenberg", lambda mse: float(np.sqrt(mse)) / heisenberg
    bound, n_probes = float(inner.bound), int(inner.n_probes)
    return "qloss", "qloss_over_bound", lambda qloss: n_probes * qloss / bound


class QlossCallback(BaseCallback):
    """Records the final loss of the episodes that ended in each rollout on SB3's logger.

    ``rollout/<loss>_mean`` and ``rollout/<figure>`` (:func:`episode_figure`: ``qloss_mean`` and
    ``qloss_over_bound`` on a probe-count env, ``squared_error_mean`` and ``rmse_over_heisenberg`` on a resource
    env) appear beside SB3's ``rollout/ep_rew_mean`` in every format the logger writes (stdout, csv,
    TensorBoard). The final loss is the info of an episode's last step, which SB3 marks with
    ``info["episode"]`` (a ``Monitor`` or ``VecMonitor``). ``callback`` (optional) gets the same numbers as one
    dict per rollout.
    """

    def __init__(self, env: Any, callback: Callable[[dict[str, Any]], None] | None = None):
        super().__init__()
        self.loss_key, self.figure_name, self.figure = episode_figure(env)
        self.user_callback = callback
        self.returns: list[float] = []
        self.losses: list[float] = []
        self.start = time.perf_counter()
        self.rollout = 0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
                self.losses.append(float(info[self.loss_key]))
        return True

    def _on_rollout_end(self) -> None:
        if self.losses:
            loss = float(np.mean(self.losses))
            self.logger.record(f"rollout/{self.loss_key}_mean", loss)
            self.logger.record(f"rollout/{self.figure_name}", self.figure(loss))
            if self.user_callback is not None:
                self.user_callback({"iteration": self.rollout, "env_steps": int(self.num_timesteps),
                                    "return_mean": float(np.mean(self.returns)), f"{self.loss_key}_mean": loss,
                                    self.figure_name: self.figure(loss),
                                    "wall_s": time.perf_counter() - self.start})
        self.rollout += 1
        self.returns, self.losses = [], []


def train_ppo(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    config: PPOConfig | None = None,
    seed: int = 0,
    callback: Callable[[dict[str, Any]], None] | None = None,
    log_dir: str | None = None,
    log_formats: tuple[str, ...] = ("csv",),
) -> PPOAgent:
    """Train SB3 PPO on ``num_envs`` envs (:data:`VEC_ENVS`); ``callback`` gets one row per rollout.

    With ``log_dir``, SB3's logger writes its standard scalars (``rollout/ep_rew_mean``, ``train/*``,
    ``time/fps``, ...) and :class:`QlossCallback`'s there in ``log_formats`` (SB3's: ``stdout``, ``csv``,
    ``log``, ``json``, ``tensorboard``).
    """
    config = config or PPOConfig()
    config.validate()
    seed = check_training_seed(seed)
    if seed + config.num_envs > EVALUATION_SEED:
        raise ValueError(f"seed + num_envs must stay below {EVALUATION_SEED} (the evaluation seeds), "
                         f"got {seed + config.num_envs}")
    env_kwargs = dict(env_kwargs or {})
    if config.vec_env == "make_vec":
        native = gym.make_vec(env_id, num_envs=config.num_envs, vectorization_mode="vector_entry_point",
                              autoreset_mode="SameStep", **env_kwargs)
        vec_env = monitored = VecMonitor(GymnasiumVecEnv(native))  # PPO seeds it: seeds seed + i
    else:
        vec_env = monitored = make_vec_env(lambda: gym.make(env_id, **env_kwargs), n_envs=config.num_envs, seed=seed)
        native = vec_env.envs[0]
    with torch_threads(config.torch_threads):  # see PPOConfig.torch_threads; the caller's setting comes back
        model = PPO("MlpPolicy", monitored, n_steps=config.n_steps, batch_size=config.batch_size,
                    n_epochs=config.n_epochs, learning_rate=config.learning_rate, gamma=config.gamma,
                    gae_lambda=config.gae_lambda, ent_coef=config.ent_coef,
                    policy_kwargs={"net_arch": config.net_arch, "log_std_init": config.log_std_init},
                    use_sde=config.use_sde, sde_sample_freq=-1, seed=seed, device="cpu", verbose=0)
        # Without a logger of its own SB3 makes an empty /tmp/SB3-<date> folder for every run.
        model.set_logger(configure(log_dir, list(log_formats)) if log_dir is not None else Logger(None, []))
        start = time.perf_counter()
        model.learn(total_timesteps=config.total_timesteps,
                    callback=QlossCallback(native, callback))
    config_of = getattr(native.unwrapped, "config", None)
    # a resource env has no probe-count variant: its id and the kwargs given name it (as the resource CEM's)
    described = {"env_id": config_of.env_id, "package_version": interferometer_gym.__version__} \
        if isinstance(config_of, ResourceConfig) else env_metadata(native)
    metadata = {**described, "seed": seed, "budget": {"env_steps": int(model.num_timesteps)},
                "env_kwargs": env_kwargs, "config": asdict(config), "net_arch": config.net_arch,
                "use_sde": config.use_sde, "obs_dim": observation_dim(native),
                "wall_s": round(time.perf_counter() - start, 1)}
    vec_env.close()
    return PPOAgent(model.policy, metadata)
