"""PPO in one file, cleanrl style, on the public interface: ``gym.make_vec`` with env kwargs alone.

    python scripts/ppo_cleanrl.py --total-timesteps 2000000 --seed 1
    python scripts/ppo_cleanrl.py --total-timesteps 20000 --num-envs 8 --n-probes 20   # a quick look

Reads top to bottom: arguments, seeding, the native vector env, the agent, the rollout/update loop,
then a score on a reduced ``core`` protocol with ``interferometer_gym.evaluation.evaluate``. Every rollout
logs the mean episode return and the final ``N Qloss / bound`` of the episodes that ended (1 is the
quantum Cramér-Rao bound); to stdout, to ``--log-csv`` (written atomically; an existing file is replaced only
with ``--overwrite``) and, when tensorboard is installed, to
``--tensorboard``. Adapted from cleanrl's ``ppo_continuous_action.py`` (MIT licence); only the env
differs: the recommended modes (``reward="log_trace"``, ``observation="log"``, ``action="relative"``)
and ``autoreset_mode="SameStep"`` (the step that ends an episode returns the next episode's first
observation, the semantics cleanrl's loop assumes). Every episode has exactly ``n_probes`` steps, so
all envs end their episodes together and nothing is truncated.
"""

from __future__ import annotations

import argparse
import csv
import random
import time
from contextlib import nullcontext
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions.normal import Normal

import interferometer_gym  # noqa: F401 (registers the env ids)
from interferometer_gym.evaluation import EVALUATION_SEED, evaluate
from interferometer_gym.files import AtomicFile, check_output


@dataclass
class Args:
    env_id: str = "FourArm-v0"
    seed: int = 1  # training seed; env i starts from seed + i, below the evaluation seeds
    n_probes: int = 100  # steps per episode
    n_particles: int = 1000
    total_timesteps: int = 2_000_000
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
    log_csv: str = ""  # a CSV file of the per-rollout log ("" for none)
    overwrite: bool = False  # replace an existing --log-csv file
    tensorboard: str = ""  # a TensorBoard folder ("" for none; needs tensorboard installed)


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in fields(Args):
        if isinstance(f.default, bool):
            parser.add_argument("--" + f.name.replace("_", "-"), action="store_true")
        else:
            parser.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default)
    args = Args(**vars(parser.parse_args(argv)))
    if args.seed + args.num_envs > EVALUATION_SEED:
        parser.error(f"--seed + --num-envs must stay below {EVALUATION_SEED} (the evaluation seeds)")
    if args.log_csv:
        try:  # before training, not after it
            check_output(args.log_csv, args.overwrite)
        except OSError as err:
            parser.error(f"--log-csv: {err}")
    return args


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


class Sampled:
    """``agent`` acting with sampled actions even when asked for deterministic ones (the evaluator asks)."""

    def __init__(self, agent: Agent):
        self.agent = agent

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        return self.agent.predict(obs, state, episode_start, deterministic=False)


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(argv)
    env_kwargs = {"n_probes": args.n_probes, "n_particles": args.n_particles,
                  "reward": "log_trace", "observation": "log", "action": "relative"}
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
    envs.close()
    if writer is not None:
        writer.close()

    if args.eval_truths > 0:  # the score: strict mean N Qloss / bound on the first truths of the core protocol
        env_modes = {k: v for k, v in env_kwargs.items() if k != "n_probes"}
        for name, policy in (("mean action", agent), ("sampled", Sampled(agent))):
            results = evaluate(policy, args.env_id, env_modes, "core", n_truths=args.eval_truths,
                               repetitions=args.eval_repetitions, n_probes=args.n_probes)
            score = results["curves"]["strict_mean_over_bound"][-1]  # at N = n_probes
            row[f"eval_{name.replace(' ', '_')}"] = score
            print(f"core protocol, {args.eval_truths} truths x {args.eval_repetitions} runs, N = {args.n_probes}, "
                  f"{name}: strict mean N Qloss / bound = {score:.3f}")
    return row


if __name__ == "__main__":
    main()
