"""Ray backend: rollouts split over Ray tasks, and Ray actors that each hold their own object (e.g. a vector env).

Nothing here imports Ray at module level; Ray (the ``ray`` extra, ``pip install -e ".[ray]"``) is imported
only when a ``backend="ray"`` call runs. :func:`init_ray` connects to the cluster named by ``RAY_ADDRESS``
when it is set and otherwise starts a local one, once per process (a process that has already called
``ray.init`` keeps its session). ``docs/scaling-out.md`` shows the whole picture.

Reproducibility: work is split into contiguous, deterministic chunks (:func:`split_range`) and the
results are put back together in chunk order, so a run gives the same numbers whatever the number of
workers, as long as each chunk's result does not depend on the other chunks (true of the rollouts,
whose episodes are seeded one by one, and of agents whose action depends only on the observation).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["BACKENDS", "ActorPool", "check_backend", "init_ray", "rollout_on_ray", "split_range", "worker_count"]

#: Where the work runs: ``"local"`` (this process) or ``"ray"`` (Ray tasks or actors).
BACKENDS = ("local", "ray")


def check_backend(backend: str, num_workers: int | None) -> str:
    """``backend``, or ``ValueError`` for an unknown one or a ``num_workers`` that is not ``None`` or an int >= 1.

    ``num_workers`` applies to ``backend="ray"`` only (``None`` there means one worker per CPU of the cluster).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")
    if num_workers is not None:
        if not isinstance(num_workers, (int, np.integer)) or isinstance(num_workers, bool) or num_workers < 1:
            raise ValueError(f"num_workers must be an integer >= 1 or None, got {num_workers!r}")
        if backend == "local":
            raise ValueError(f"num_workers={num_workers} needs backend='ray'; the local backend runs in this process")
    return backend


def split_range(n: int, parts: int) -> list[tuple[int, int]]:
    """``min(n, parts)`` contiguous ``(start, stop)`` chunks covering ``range(n)``, sizes differing by at most one.

    The first ``n % parts`` chunks are the longer ones; the split depends on ``n`` and ``parts`` only.
    """
    if not isinstance(n, (int, np.integer)) or n < 1 or not isinstance(parts, (int, np.integer)) or parts < 1:
        raise ValueError(f"split_range needs integers n >= 1 and parts >= 1, got n={n!r}, parts={parts!r}")
    parts = min(int(n), int(parts))
    size, extra = divmod(int(n), parts)
    bounds, start = [], 0
    for i in range(parts):
        stop = start + size + (i < extra)
        bounds.append((start, stop))
        start = stop
    return bounds


def _ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise ImportError('backend="ray" needs Ray: pip install -e ".[ray]" (see docs/scaling-out.md)') from err
    return ray


def init_ray(num_cpus: int | None = None) -> Any:
    """Ray, connected: to the running cluster at ``RAY_ADDRESS`` when set, else to a new local one.

    A new one even when a ``ray start`` cluster runs on this machine (plain ``ray.init()`` would join
    it): which cluster does the work is said by ``RAY_ADDRESS`` alone.

    ``num_cpus`` sizes a new local cluster (``None``: all cores of this machine); it cannot be set when
    connecting to a cluster. A process whose Ray session is already up keeps it (``num_cpus`` is then ignored).
    The local cluster's workers run at the caller's priority (niceness 0, or ``RAY_worker_niceness``), not
    at Ray's default 15, which on a shared machine gives way to every other job and slows the workers
    below a single local process.
    """
    ray = _ray()
    address = os.environ.get("RAY_ADDRESS")
    if address and num_cpus is not None:
        raise ValueError(f"num_cpus sizes a local cluster; RAY_ADDRESS={address!r} names a running one")
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
                     _system_config={"worker_niceness": int(os.environ.get("RAY_worker_niceness", "0"))})
    return ray


def worker_count(num_workers: int | None) -> int:
    """``num_workers``, or the cluster's CPU count for ``None`` (Ray must be initialised)."""
    if num_workers is not None:
        return int(num_workers)
    return max(1, int(_ray().cluster_resources().get("CPU", 1)))


def _put(ray: Any, value: Any, what: str) -> Any:
    """``ray.put(value)``, with a clear error when ``value`` cannot be pickled to ship to the workers."""
    try:
        return ray.put(value)
    except ImportError:  # Ray's own dependencies (its serialiser imports pyarrow), not the value: as it is
        raise
    except Exception as err:  # Ray raises TypeError or its own pickling errors, depending on the object
        raise TypeError(f"the {what} ({type(value).__name__}) cannot be pickled to ship to Ray workers: {err}; "
                        "use backend='local' or make it picklable") from err


def _limit_threads(ray: Any) -> None:
    """Give the numba kernels of this worker as many threads as the CPUs Ray assigned it (at least one).

    Numba starts one thread per core in every process; two workers on two cores would each run two.
    The threaded kernels compute each row on its own, so the thread count does not change results.
    """
    import numba

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
    numba.set_num_threads(max(1, min(numba.config.NUMBA_NUM_THREADS, int(cpus))))


def _run_task(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """The body of a Ray task: ``fn(*args, **kwargs)`` with the worker's threads limited to its CPUs."""
    ray = _ray()
    _limit_threads(ray)
    return fn(*args, **kwargs)


def rollout_on_ray(
    rollout: Callable[..., dict[str, np.ndarray]],
    agent: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    truths: np.ndarray,
    repetitions: int,
    seed: int,
    num_workers: int | None,
    progress: bool = False,
    **kwargs: Any,
) -> dict[str, np.ndarray]:
    """``rollout(agent, env_id, env_kwargs, truths, repetitions, seed, **kwargs)`` split over Ray tasks by truths.

    The chunk of truths ``[a, b)`` runs as ``rollout(..., truths[a:b], repetitions, seed + a * repetitions)``,
    so every episode keeps its seed, and the chunks' arrays are concatenated in order: the result is the
    local one, bit for bit, for any ``num_workers`` (for an agent whose action depends only on its
    observation; one with its own generator, e.g. random, draws from a copy of it in each task).
    """
    ray = init_ray()
    chunks = split_range(truths.shape[0], worker_count(num_workers))
    task = ray.remote(num_cpus=1)(_run_task)
    agent_ref = _put(ray, agent, "agent")
    futures = [task.remote(rollout, agent_ref, env_id, env_kwargs, truths[a:b], repetitions, seed + a * repetitions,
                           **kwargs)
               for a, b in chunks]
    if progress:
        from tqdm.auto import tqdm

        with tqdm(total=truths.shape[0] * repetitions, unit="episode", desc=f"{env_id} rollouts on Ray") as bar:
            pending = list(futures)
            sizes = {f: (b - a) * repetitions for f, (a, b) in zip(futures, chunks, strict=True)}
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                bar.update(sizes[done[0]])
    parts = ray.get(futures)
    return {key: np.concatenate([part[key] for part in parts], axis=0) for key in parts[0]}


class _Holder:
    """The Ray actor's body: builds its object once, then runs its methods."""

    def __init__(self, factory: Callable[[], Any]):
        _limit_threads(_ray())  # an actor holds no CPU: one thread
        self.obj = factory()

    def call(self, method: str, *args: Any) -> Any:
        return getattr(self.obj, method)(*args)


class ActorPool:
    """One Ray actor per factory, each holding the object ``factory()`` built on its worker.

    :meth:`call_each` sends the i-th argument tuple to the i-th actor and returns the results in the
    same order. Actors reserve no CPU while they run (Ray's default for actors), so a pool may be larger
    than the cluster; the work of the calls still shares the cluster's cores. :meth:`close` ends the actors.
    """

    def __init__(self, factories: Sequence[Callable[[], Any]]):
        if not factories:
            raise ValueError("ActorPool needs at least one factory")
        self.ray = init_ray()
        actor = self.ray.remote(_Holder)
        self.actors = [actor.remote(_put(self.ray, factory, "actor factory")) for factory in factories]

    def call_each(self, method: str, args: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[actor_i.obj.method(*args[i]) for i]``, run in parallel."""
        if len(args) != len(self.actors):
            raise ValueError(f"call_each needs one argument tuple per actor ({len(self.actors)}), got {len(args)}")
        return self.ray.get([a.call.remote(method, *arg) for a, arg in zip(self.actors, args, strict=True)])

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []

