"""PPO in one file, cleanrl style, on the public interface: ``gym.make_vec`` with env kwargs alone.

    python scripts/ppo_cleanrl.py --seed 1 --out runs/ppo-cleanrl/agent.npz      # about 1 M steps, 3 CPU minutes
    python scripts/ppo_cleanrl.py --total-timesteps 20000 --num-envs 8 --n-probes 20 --out runs/look/agent.npz

Reads top to bottom: arguments, seeding, the native vector env, the agent, the rollout/update loop, the
trained policy saved as a project agent (``--out``: ``agent.npz`` + ``agent.json``, a
``baselines.PPOAgent`` with the env's metadata, which ``scripts/evaluate.py --agent runs/.../agent.npz``
scores and the leaderboard ranks), then a score on a reduced ``core`` protocol with
``interferometer_gym.evaluation.evaluate``, beside random feedback's on the same episodes. Every rollout
logs the mean episode return and the final ``N Qloss / bound`` of the episodes that ended (1 is the
quantum Cramér-Rao bound); to stdout, to ``--log-csv`` (written atomically; an existing file is replaced only
with ``--overwrite``) and, when tensorboard is installed, to
``--tensorboard``. Adapted from cleanrl's ``ppo_continuous_action.py`` (MIT licence); only the env
differs: the recommended modes (``reward="log_trace"``, ``observation="log"``, ``action="relative"``,
training truths ``truth_margin=0.3`` inside the box, where the ``core`` protocol's lie) and
``autoreset_mode="SameStep"`` (the step that ends an episode returns the next episode's first
observation, the semantics cleanrl's loop assumes). Every episode has exactly ``n_probes`` steps, so
all envs end their episodes together and nothing is truncated. Every argument is checked before training
starts; a bad one exits with a one-line message.
"""

from __future__ import annotations

import argparse
import csv
import random
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn
from torch.distributions.normal import Normal

import interferometer_gym  # noqa: F401 (registers the env ids)
from baselines import RandomAgent
from baselines.agents import env_metadata, metadata_path
from baselines.ppo import PPOAgent
from interferometer_gym.analysis.cli import (
    FINITE_FLOAT,
    NON_NEGATIVE_FLOAT,
    NON_NEGATIVE_INT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    TRAINING_SEED_ARG,
    run_command,
)
from interferometer_gym.evaluation import EVALUATION_SEED, evaluate
from interferometer_gym.families import CORE_MARGIN
from interferometer_gym.files import AtomicFile, check_output
from interferometer_gym.validation import check_float, cli_type

UNIT_INTERVAL = cli_type(check_float, float, 0.0, 1.0)


@dataclass
class Args:
    env_id: str = "FourArm-v1"
    seed: int = 1  # training seed; env i starts from seed + i, below the evaluation seeds
    n_probes: int = 100  # steps per episode
    n_particles: int = 1000
    total_timesteps: int = 998_400  # about 1 M: 312 whole rollouts of 32 envs x 100 probes
    num_envs: int = 32
    learning_rate: float = 3e-4
    gamma: float = 1.0  # the return telescopes to log Tr Cov_0 - log Tr Cov_N: no discount
    gae_lambda: float = 0.95
    num_minibatches: int = 8
    update_epochs: int = 10
    clip_coef: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    init_logstd: float = -1.0  # exploration noise std exp(-1) = 0.37 on actions in [-1, 1]
    torch_threads: int = 1  # tiny networks: one thread is several times faster than torch's default
    eval_truths: int = 20  # the score at the end: the first truths of the core protocol ...
    eval_repetitions: int = 5  # ... this many runs each (0 truths: no score)
    out: str = "runs/ppo-cleanrl/agent.npz"  # the trained policy ("" for none)
    log_csv: str = ""  # a CSV file of the per-rollout log ("" for none)
    overwrite: bool = False  # replace an existing --out or --log-csv file
    tensorboard: str = ""  # a TensorBoard folder ("" for none; needs tensorboard installed)


#: ``--help`` text and argparse ``type=`` (the shared validators: a bad value exits 2 naming the flag) per argument.
HELP: dict[str, tuple[str, Any]] = {
    "env_id": ("env id (the -v1 ids are the recommended ones)", str),
    "seed": (f"training seed in [0, {EVALUATION_SEED}); env i starts from seed + i", TRAINING_SEED_ARG),
    "n_probes": ("probes (steps) per episode", POSITIVE_INT),
    "n_particles": ("particles of the filter", POSITIVE_INT),
    "total_timesteps": ("env steps to train for (whole rollouts of num_envs x n_probes)", POSITIVE_INT),
    "num_envs": ("episodes stepped together (one rollout: one episode each)", POSITIVE_INT),
    "learning_rate": ("Adam's learning rate", POSITIVE_FLOAT),
    "gamma": ("discount (1: the return telescopes)", UNIT_INTERVAL),
    "gae_lambda": ("GAE's lambda", UNIT_INTERVAL),
    "num_minibatches": ("minibatches per epoch (at most num_envs x n_probes)", POSITIVE_INT),
    "update_epochs": ("epochs over each rollout", POSITIVE_INT),
    "clip_coef": ("PPO's clip range", POSITIVE_FLOAT),
    "ent_coef": ("entropy bonus", NON_NEGATIVE_FLOAT),
    "vf_coef": ("value loss weight", NON_NEGATIVE_FLOAT),
    "max_grad_norm": ("gradient norm clip", POSITIVE_FLOAT),
    "init_logstd": ("initial log std of the Gaussian policy", FINITE_FLOAT),
    "torch_threads": ("torch.set_num_threads", POSITIVE_INT),
    "eval_truths": ("core truths of the final score (0: no score)", NON_NEGATIVE_INT),
    "eval_repetitions": ("runs per truth of the final score", POSITIVE_INT),
    "out": ("the trained policy, a project agent (.npz + .json; '' for none)", str),
    "log_csv": ("CSV file of the per-rollout log ('' for none)", str),
    "overwrite": ("replace an existing --out or --log-csv file", None),
    "tensorboard": ("TensorBoard folder ('' for none)", str),
}


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in fields(Args):
        text, kind = HELP[f.name]
        if isinstance(f.default, bool):
            parser.add_argument("--" + f.name.replace("_", "-"), action="store_true", help=text)
        else:
            parser.add_argument("--" + f.name.replace("_", "-"), type=kind, default=f.default, help=text)
    args = Args(**vars(parser.parse_args(argv)))
    if args.seed + args.num_envs > EVALUATION_SEED:
        parser.error(f"--seed + --num-envs must stay below {EVALUATION_SEED} (the evaluation seeds)")
    if args.num_minibatches > args.num_envs * args.n_probes:
        parser.error(f"--num-minibatches {args.num_minibatches} is more than a rollout's "
                     f"{args.num_envs * args.n_probes} steps (--num-envs x --n-probes)")
    if args.eval_truths and args.eval_truths * args.eval_repetitions < 2:
        parser.error("the final score needs at least two runs (--eval-truths x --eval-repetitions >= 2)")
    outputs = {"--log-csv": [args.log_csv] if args.log_csv else [],
               "--out": [agent_path(args), metadata_path(agent_path(args))] if args.out else []}
    for flag, paths in outputs.items():
        for path in paths:
            try:  # before training, not after it
                check_output(path, args.overwrite, create_parent=flag == "--out")
            except OSError as err:
                parser.error(f"{flag}: {err}")
    return args


def agent_path(args: Args) -> Path:
    """Where ``--out`` saves the agent's arrays (``.npz``; its ``.json`` metadata beside it)."""
    return Path(args.out).with_suffix(".npz")


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """cleanrl's continuous-action actor-critic: two 64-unit tanh MLPs and a state-independent log std."""

    def __init__(self, obs_dim: int, action_dim: int, init_logstd: float):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                        nn.Tanh(), layer_init(nn.Linear(64, action_dim), std=0.01))
        self.actor_logstd = nn.Parameter(torch.full((1, action_dim), init_logstd))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        probs = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3's policy interface, for ``interferometer_gym.evaluation.evaluate``: the mean action
        (``deterministic``) or a sample, clipped onto the action box."""
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32)
            action = self.actor_mean(x) if deterministic else self.get_action_and_value(x)[0]
        return np.clip(action.numpy(), -1.0, 1.0), state


def as_project_agent(agent: Agent, envs: Any, args: Args, env_kwargs: dict[str, Any], env_steps: int,
                     wall_s: float) -> PPOAgent:
    """The trained actor-critic as a ``baselines.PPOAgent``: cleanrl's two 64-unit tanh MLPs and log std are SB3's
    ``ActorCriticPolicy`` with ``net_arch=[64, 64]``, layer for layer, so the project's saving, loading, evaluation
    and leaderboard take it. It samples its actions (``stochastic``), as the shipped PPO does."""
    policy = ActorCriticPolicy(envs.single_observation_space, envs.single_action_space, lambda _: 0.0,
                               net_arch=[64, 64])
    mean, critic = agent.actor_mean, agent.critic
    state = {"log_std": agent.actor_logstd[0], "action_net.weight": mean[4].weight, "action_net.bias": mean[4].bias,
             "value_net.weight": critic[4].weight, "value_net.bias": critic[4].bias}
    for net, layers in (("policy_net", mean), ("value_net", critic)):
        for i in (0, 2):
            state[f"mlp_extractor.{net}.{i}.weight"] = layers[i].weight
            state[f"mlp_extractor.{net}.{i}.bias"] = layers[i].bias
    policy.load_state_dict({key: value.detach().clone() for key, value in state.items()})
    metadata = env_metadata(envs, seed=args.seed, budget={"env_steps": env_steps}, env_kwargs=env_kwargs,
                            net_arch=[64, 64], use_sde=False, trainer="scripts/ppo_cleanrl.py",
                            train_wall_s=round(wall_s, 1), obs_dim=envs.single_observation_space.shape[0],
                            command=" ".join(["python", "scripts/ppo_cleanrl.py", *sys.argv[1:]]))
    return PPOAgent(policy, metadata)


class Sampled:
    """``agent`` acting with sampled actions even when asked for deterministic ones (the evaluator asks)."""

    def __init__(self, agent: Agent):
        self.agent = agent

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        return self.agent.predict(obs, state, episode_start, deterministic=False)


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(argv)
    env_kwargs = {"n_probes": args.n_probes, "n_particles": args.n_particles,
                  "reward": "log_trace", "observation": "log", "action": "relative", "truth_margin": CORE_MARGIN}
    batch_size = args.num_envs * args.n_probes  # one whole episode per env and rollout
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = max(1, args.total_timesteps // batch_size)

    # seeding: Python, NumPy, torch, and the envs (env i from seed + i)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.torch_threads)

    envs = gym.make_vec(args.env_id, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode="SameStep", **env_kwargs)
    bound = envs.unwrapped.bound  # Tr F_Q^-1 per probe: N Qloss / bound = 1 is the quantum Cramér-Rao bound
    obs_dim, action_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(obs_dim, action_dim, args.init_logstd)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    writer = None
    if args.tensorboard:
        from torch.utils.tensorboard import SummaryWriter  # optional dependency

        writer = SummaryWriter(args.tensorboard)
    # the log is written atomically: rows go to a temporary file beside --log-csv, moved into place when the
    # training ends (removed if it fails); an existing file is replaced only with --overwrite (checked above)
    log_file = AtomicFile(args.log_csv, args.overwrite, "w", newline="") if args.log_csv else None
    log_writer = None

    obs = torch.zeros((args.n_probes, args.num_envs, obs_dim))
    actions = torch.zeros((args.n_probes, args.num_envs, action_dim))
    logprobs = torch.zeros((args.n_probes, args.num_envs))
    rewards = torch.zeros((args.n_probes, args.num_envs))
    dones = torch.zeros((args.n_probes, args.num_envs))
    values = torch.zeros((args.n_probes, args.num_envs))

    global_step, start = 0, time.perf_counter()
    next_obs_np, _ = envs.reset(seed=args.seed)
    next_obs, next_done = torch.as_tensor(next_obs_np), torch.zeros(args.num_envs)
    episode_return = np.zeros(args.num_envs)
    row: dict[str, float] = {}
    with log_file if log_file is not None else nullcontext():  # commits on success, discards on an error
        for iteration in range(1, num_iterations + 1):
            finished_returns, finished_qloss = [], []
            for step in range(args.n_probes):
                global_step += args.num_envs
                obs[step], dones[step] = next_obs, next_done
                with torch.no_grad():
                    action, logprob, _, value = agent.get_action_and_value(next_obs)
                values[step], actions[step], logprobs[step] = value.flatten(), action, logprob
                # the env refuses actions outside its box [-1, 1]: clip the Gaussian sample (the log-prob stays the
                # sample's, as in cleanrl)
                next_obs_np, reward, terminations, truncations, infos = envs.step(np.clip(action.numpy(), -1.0, 1.0))
                episode_return += reward
                done = np.logical_or(terminations, truncations)
                rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
                next_obs, next_done = torch.as_tensor(next_obs_np), torch.as_tensor(done, dtype=torch.float32)
                if done.any():  # SameStep: the ended episodes' last info is in final_info, masked by _final_info
                    ended = infos["_final_info"]
                    finished_returns += episode_return[ended].tolist()
                    finished_qloss += infos["final_info"]["qloss"][ended].tolist()
                    episode_return[ended] = 0.0

            # generalised advantage estimation (cleanrl's, bootstrapping from the value of the next observation)
            with torch.no_grad():
                next_value = agent.get_value(next_obs).reshape(1, -1)
                advantages = torch.zeros_like(rewards)
                lastgaelam = 0
                for t in reversed(range(args.n_probes)):
                    nextnonterminal = 1.0 - (next_done if t == args.n_probes - 1 else dones[t + 1])
                    nextvalues = next_value if t == args.n_probes - 1 else values[t + 1]
                    delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                    advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
                returns = advantages + values

            b_obs, b_actions = obs.reshape((-1, obs_dim)), actions.reshape((-1, action_dim))
            b_logprobs, b_advantages = logprobs.reshape(-1), advantages.reshape(-1)
            b_returns = returns.reshape(-1)
            b_inds = np.arange(batch_size)
            for _ in range(args.update_epochs):
                np.random.shuffle(b_inds)
                for begin in range(0, batch_size, minibatch_size):
                    mb = b_inds[begin:begin + minibatch_size]
                    _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                    ratio = (newlogprob - b_logprobs[mb]).exp()
                    mb_adv = b_advantages[mb]
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                    pg_loss = torch.max(-mb_adv * ratio,
                                        -mb_adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                    v_loss = 0.5 * ((newvalue.view(-1) - b_returns[mb]) ** 2).mean()
                    loss = pg_loss - args.ent_coef * entropy.mean() + v_loss * args.vf_coef
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                    optimizer.step()

            row = {"iteration": iteration, "global_step": global_step,
                   "return_mean": float(np.mean(finished_returns)),
                   "qloss_over_bound": float(args.n_probes * np.mean(finished_qloss) / bound),
                   "steps_per_s": global_step / (time.perf_counter() - start)}
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
            if log_file is not None:
                log_writer = log_writer or csv.DictWriter(log_file, fieldnames=list(row))
                if iteration == 1:
                    log_writer.writeheader()
                log_writer.writerow(row)
            if writer is not None:
                for key in ("return_mean", "qloss_over_bound", "steps_per_s"):
                    writer.add_scalar(f"charts/{key}", row[key], global_step)
    wall_s = time.perf_counter() - start
    if args.out:
        saved = as_project_agent(agent, envs, args, env_kwargs, global_step, wall_s).save(agent_path(args),
                                                                                          args.overwrite)
        print(f"saved {saved} ({wall_s:.0f} s): python scripts/evaluate.py --agent {saved} --env {args.env_id}")
    envs.close()
    if writer is not None:
        writer.close()

    if args.eval_truths > 0:  # the score: strict mean N Qloss / bound on the first truths of the core protocol
        reduced = {"n_truths": args.eval_truths, "repetitions": args.eval_repetitions, "n_probes": args.n_probes}
        modes = {k: v for k, v in env_kwargs.items() if k not in ("n_probes", "truth_margin")}
        random_feedback = RandomAgent(envs.single_action_space, seed=0)  # uniform controls: absolute actions
        for name, policy, kwargs in (("mean action", agent, modes), ("sampled", Sampled(agent), modes),
                                     ("random feedback", random_feedback, {"n_particles": args.n_particles})):
            results = evaluate(policy, args.env_id, kwargs, "core", **reduced)
            score = results["curves"]["strict_mean_over_bound"][-1]  # at N = n_probes
            se = results["curves"]["strict_mean_over_bound_se"][-1]
            row[f"eval_{name.replace(' ', '_')}"] = score
            print(f"core protocol, {args.eval_truths} truths x {args.eval_repetitions} runs, N = {args.n_probes}, "
                  f"{name}: strict mean N Qloss / bound = {score:.3f} ± {se:.3f}")
    return row


if __name__ == "__main__":
    sys.exit(run_command(main))
