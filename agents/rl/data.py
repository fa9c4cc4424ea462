"""What the RL agents learn from: the ``standard/train`` episodes mixed with fault-free
engines over the envelope, the curriculum's large faults, the observation entries that never
change in training, and behaviour cloning of a classifier's stopping rule (the PPO agent's
warm start)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from fdigym.agents.datasets import fault_free_envelope_episodes, training_episodes
from fdigym.agents.rl.settings import RLSettings
from fdigym.agents.train import CALIBRATION_SEED
from fdigym.envs.ge21_env import GE21VectorEnv, simulate_observations
from fdigym.envs.reference import REFERENCE_TIME, StartupReference


def fault_size(fault: dict) -> float:
    """How large a fault gets: ``|magnitude|``, a drift's rate times 10 s, inf for stuck and
    dead readings (the curriculum's measure)."""
    if "magnitude" in fault:
        return abs(float(fault["magnitude"]))
    if "rate" in fault:
        return abs(float(fault["rate"])) * 10.0
    return float("inf")


def training_mix(
    episodes: int, fault_free: int, settings: RLSettings
) -> tuple[list[int], list[dict]]:
    """``episodes`` standard/train episodes (ages drawn over ``settings.deterioration``) and
    ``fault_free`` fault-free engines over the whole envelope, interleaved in a fixed order."""
    seeds, options = training_episodes(episodes, first=0, deterioration=settings.deterioration)
    quiet = fault_free_envelope_episodes(fault_free, CALIBRATION_SEED)
    seeds, options = seeds + quiet[0], options + quiet[1]
    order = np.random.default_rng(settings.seed).permutation(len(seeds))
    return [seeds[k] for k in order], [options[k] for k in order]


def constant_features(
    episodes: tuple[list[int], list[dict]], settings: RLSettings, *, n: int = 1000
) -> tuple[int, ...]:
    """Observation entries that never change over the first ``n`` training ``episodes``
    (whole episodes in the training env, 250 at a time): the ones the policy must ignore."""
    seeds, options = episodes[0][:n], episodes[1][:n]
    low = high = None
    for start in range(0, len(seeds), 250):
        obs = simulate_observations(
            len(seeds[start : start + 250]),
            seed=seeds[start : start + 250],
            options=options[start : start + 250],
            **settings.env_kwargs,
        )
        flat = obs.reshape(-1, obs.shape[-1])
        lo, hi = flat.min(0), flat.max(0)
        low = lo if low is None else np.minimum(low, lo)
        high = hi if high is None else np.maximum(high, hi)
    return tuple(int(k) for k in np.flatnonzero(high == low))


def curriculum_episodes(
    episodes: tuple[list[int], list[dict]], magnitude: float
) -> tuple[list[int], list[dict]]:
    """The episodes whose faults are all at least ``magnitude`` large (fault-free kept)."""
    keep = [
        k
        for k, o in enumerate(episodes[1])
        if all(fault_size(f) >= magnitude for f in o.get("faults", []))
    ]
    return [episodes[0][k] for k in keep], [episodes[1][k] for k in keep]


def teacher_decisions(
    teacher: Any, settings: RLSettings, *, progress: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Behaviour-cloning data: the agent's observations at every decision sample of watched
    ``standard/train`` episodes and what the classifier ``teacher``'s stopping rule does there
    (watch, or the component it would declare), ``(samples, features)`` and ``(samples,)``;
    the teacher reads its own stream's features (the env's innovations, or the GLR features
    of the agent's ``glr`` observations). Episodes are watched to their end, so the states
    after the teacher's declaration (which a hesitant student reaches) are labelled too.
    (Carrying the first declaration forward instead was measured worse: balanced accuracy
    0.881 against 0.914 after cloning, on 210 validation episodes, with false alarms where
    the evidence had faded.)"""
    seeds, options = training_mix(settings.bc_episodes, settings.bc_fault_free, settings)
    chunk = 500
    xs, ys = [], []
    for start in tqdm(range(0, len(seeds), chunk), desc="teacher", disable=not progress):
        rows = slice(start, start + chunk)
        venv = GE21VectorEnv(num_envs=len(seeds[rows]), **settings.env_kwargs)
        obs, _ = venv.reset(seed=seeds[rows], options={"per_env": options[rows]})
        warm_up = StartupReference.steps_for(REFERENCE_TIME, venv.config.dt)
        observations = settings.make_observations()
        if observations is not None:
            observations.reset(venv.num_envs)
        teacher.reset(venv.num_envs)
        watch = np.zeros(venv.num_envs, dtype=np.int64)
        for k in range(venv.config.max_steps):
            if observations is None:
                features, ready = obs, np.full(venv.num_envs, k >= warm_up)
            else:
                observations.update(obs, np.full(venv.num_envs, k == 0))
                features, ready = observations.last, observations.ready
            actions = teacher.stop(teacher.input_log_odds(features[:, None, :], ready))
            if k >= warm_up and k % settings.action_repeat == 0:
                xs.append(obs.copy() if observations is None else observations.observe())
                ys.append(actions)
            obs = venv.step(watch)[0]
    return np.concatenate(xs), np.concatenate(ys)


def behaviour_cloning(model: Any, x: np.ndarray, y: np.ndarray, epochs: int, seed: int) -> float:
    """Fit the policy's action distribution to the teacher's actions (cross-entropy, Adam,
    ``epochs`` passes shuffled by ``seed``); the final epoch's mean loss."""
    policy = model.policy
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(seed)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    loss_sum = 0.0
    for _ in range(epochs):
        order = torch.randperm(len(xt), generator=generator)
        loss_sum, batches = 0.0, 0
        for idx in order.split(4096):
            loss = -policy.get_distribution(xt[idx]).log_prob(yt[idx]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_sum, batches = loss_sum + float(loss.detach()), batches + 1
        loss_sum /= batches
    return loss_sum
