"""The toy agent of the worked example in docs/design.md §8 ("Adding an agent"), registered by
tests/test_agent_registry.py: the smallest agent ``make_agent`` builds and ``Agent.load`` reads back."""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.agents import Agent, env_metadata, observation_dim


class ToyAgent(Agent):
    """One action drawn from ``seed`` when it is made, played at every probe whatever it observes."""

    name = "toy"  # the name of its registry entry, which its saved metadata records

    def __init__(self, env: Any = None, seed: int = 0, *, action: np.ndarray | None = None,
                 metadata: dict[str, Any] | None = None):
        if metadata is None:  # built for an env by make_agent; from_arrays passes what was saved
            action = np.random.default_rng(seed).uniform(-1.0, 1.0, env.action_space.shape[-1])
            metadata = {**env_metadata(env, seed=seed, budget=0), "obs_dim": observation_dim(env)}
        self.action = np.asarray(action, dtype=np.float64)
        super().__init__(metadata["obs_dim"], self.action.size, metadata)

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return np.broadcast_to(self.action, (obs.shape[0], self.action_dim))

    def arrays(self) -> dict[str, np.ndarray]:
        return {"action": self.action}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> ToyAgent:
        return cls(action=arrays["action"], metadata=metadata)
