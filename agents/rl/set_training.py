"""Training of ``ppo-sets`` (:func:`train_set_agent`): the recorded episodes, MaskablePPO on
their replay, the validation that keeps the policy of best score, the checkpoint and its
model card. One readable path, as CleanRL's scripts: record, learn in steps, measure, keep."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from sb3_contrib import MaskablePPO
from stable_baselines3.common.vec_env import VecMonitor

from fdigym import __version__
from fdigym.agents.common import shipped_checkpoint, torch_threads, weights_digest, write_checkpoint
from fdigym.agents.multi_label import NAME as TEACHER
from fdigym.agents.multi_label import SetClassifier, training_episodes
from fdigym.agents.rl import ppo
from fdigym.agents.rl.data import behaviour_cloning
from fdigym.agents.rl.set_agent import (
    FORMAT,
    NAME,
    SetAgentSettings,
    SetDecisions,
    policy_kwargs,
)
from fdigym.agents.rl.set_replay import (
    SetReplayEnv,
    SetStreams,
    agent_observation,
    record_set_streams,
)
from fdigym.isolation import (
    FIRST_DECLARATION,
    KEEP_WATCHING,
    FalseAlarmSpec,
    persistent_declaration_level,
)
from fdigym.metrics import set_metrics
from fdigym.splits import SEED_RANGES


def concatenated(parts: Sequence[SetStreams]) -> SetStreams:
    """The episodes of ``parts`` (same decisions) as one :class:`SetStreams`."""
    return SetStreams(
        *(np.concatenate([getattr(p, f) for p in parts]) for f in ("logits", "ready")),
        parts[0].times,
        np.concatenate([p.onset for p in parts]),
        [f for p in parts for f in p.faults],
    )


def replay_declarations(rule: SetDecisions, streams: SetStreams, threshold: float) -> np.ndarray:
    """Each episode's declaration times ``(E, 6)`` (NaN: never) by ``rule`` at ``threshold``
    on recorded ``streams``: the deployed agent's decisions, read from the record."""
    n, decisions = streams.ready.shape
    rule.start(n)
    declared_at = np.full(streams.onset.shape, np.nan)
    for d in range(decisions):
        rows = np.flatnonzero(streams.ready[:, d])
        if not rows.size:
            continue
        best, level = rule.levels(streams.logits[rows, d], streams.ready[rows, d], rows)
        chosen = rule.decide(rows, best, level, threshold)
        go = chosen >= 0
        declared_at[rows[go], chosen[go]] = streams.times[d]
    return declared_at


def replay_threshold(rule: SetDecisions, fault_free: SetStreams, floor: float = 0.0) -> float:
    """The false-alarm specification's level of ``rule`` on recorded fault-free streams."""
    n, decisions = fault_free.ready.shape
    flat = n * decisions
    rule.start(flat)
    best, level = rule.levels(
        fault_free.logits.reshape(flat, -1), fault_free.ready.reshape(flat), np.arange(flat)
    )
    peaks = persistent_declaration_level(
        best.reshape(n, decisions), level.reshape(n, decisions), rule.persistence, floor
    )
    # A level for the training data: the recorded streams hold no corner engines.
    spec = FalseAlarmSpec(episodes=len(peaks), corner_share=0.0)
    return float(spec.threshold(peaks, floor=floor))


def cloning_data(streams: SetStreams, level: float) -> tuple[np.ndarray, np.ndarray]:
    """What the warm start imitates on recorded ``streams``: the agent's observations along
    the ablation's own declarations (the teacher's leading undeclared logit above ``level``,
    at once) and its actions, over every ready decision."""
    n, decisions = streams.ready.shape
    rule = SetDecisions(None, 1, without_policy=True)
    rule.start(n)
    x, y = [], []
    for d in range(decisions):
        rows = np.flatnonzero(streams.ready[:, d])
        logits = streams.logits[rows, d]
        x.append(agent_observation(logits, rule.declared[rows]))
        best, levels = rule.levels(logits, streams.ready[rows, d], rows)
        chosen = rule.decide(rows, best, levels, level)
        y.append(np.where(chosen >= 0, FIRST_DECLARATION + chosen, KEEP_WATCHING))
    return np.concatenate(x), np.concatenate(y).astype(np.int64)


class Recorded:
    """The recorded episodes of a training run, per loop: training, validation and the
    fault-free engines that give the validation its level."""

    def __init__(
        self,
        teacher: SetClassifier,
        c: SetAgentSettings,
        progress: Callable[[int], None] | None = None,
    ):
        loops = len(c.loops)
        train = training_episodes(c.episodes, c.first_episode)
        validation = training_episodes(c.validation_episodes, c.first_episode + c.episodes)
        quiet = FalseAlarmSpec(episodes=c.calibration_episodes, corner_share=0.0)
        seeds = quiet.seeds().tolist()
        self.train, self.validation, self.fault_free = [], {}, {}
        for j, loop in enumerate(c.loops):
            kwargs = {"loop": loop}
            rec = dict(action_repeat=c.action_repeat, env_kwargs=kwargs, progress=progress)
            self.train.append(record_set_streams(teacher, train[j::loops], **rec))
            self.validation[loop] = record_set_streams(teacher, validation[j::loops], **rec)
            self.fault_free[loop] = record_set_streams(
                teacher,
                None,
                seeds=seeds,
                **{**rec, "env_kwargs": quiet.fault_free_kwargs(kwargs)},
            )
        self.seeds = {
            "train": _seed_span(c.first_episode, c.episodes),
            "validation": _seed_span(c.first_episode + c.episodes, c.validation_episodes),
            "fault_free": [seeds[0], seeds[-1]],
        }

    def episodes(self) -> int:
        """How many episodes were recorded."""
        counts = [len(s) for s in self.train]
        counts += [len(s) for s in (*self.validation.values(), *self.fault_free.values())]
        return sum(counts)


def _seed_span(first: int, n: int) -> list[int]:
    start = SEED_RANGES["multi/train"][0] + first
    return [start, start + n - 1]


def validation_point(rule: SetDecisions, recorded: Recorded) -> dict:
    """The deployed rule's set metrics on the validation episodes, each loop at its own
    calibrated level; ``score`` over all of them."""
    faults, declared, point = [], [], {}
    for loop, streams in recorded.validation.items():
        threshold = replay_threshold(rule, recorded.fault_free[loop])
        at = replay_declarations(rule, streams, threshold)
        m = set_metrics(streams.faults, at)
        point[loop] = {
            "threshold": threshold,
            "score": m["score"],
            "exact": m["exact_set_accuracy"],
            "false_alarms_per_episode": m["false_alarms_per_episode"],
        }
        faults += streams.faults
        declared.append(at)
    point["score"] = set_metrics(faults, np.concatenate(declared))["score"]
    return point


def train_set_agent(
    out: str | Path,
    settings: SetAgentSettings | None = None,
    *,
    teachers: str | Path | None = None,
    progress: bool = True,
    command: str = "fdigym train rl-sets",
) -> dict:
    """Train ``ppo-sets`` on the shipped ``mlp-glr-sets`` (from the folder ``teachers``, the
    shipped one by default) and save its checkpoint at ``out`` with a model card beside it
    (``.md``); returns the card. ``settings``: :class:`SetAgentSettings`' defaults by default."""
    settings = SetAgentSettings() if settings is None else settings
    with torch_threads(settings.threads):
        return _train(Path(out), settings, teachers, progress, command)


def _train(
    out: Path, c: SetAgentSettings, teachers: str | Path | None, progress: bool, command: str
) -> dict:
    from tqdm.auto import tqdm

    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    teacher = SetClassifier.from_checkpoint(shipped_checkpoint(TEACHER, teachers))
    total = c.episodes + c.validation_episodes + len(c.loops) * c.calibration_episodes
    with tqdm(total=total, unit="episode", desc="recording", disable=not progress) as bar:
        recorded = Recorded(teacher, c, bar.update)
    recording_s = time.perf_counter() - started
    env = VecMonitor(
        SetReplayEnv(concatenated(recorded.train), c.num_envs, c.declaration_rewards, c.seed)
    )
    model = _model(env, c, str(Path("runs/tensorboard") / out.stem))
    x, y = cloning_data(env.venv.streams, teacher.settings.least_logit)
    cloning_loss = behaviour_cloning(model, x, y, c.bc_epochs, c.seed)
    if c.critic_warm_up:
        ppo.warm_up_critic(model, c.critic_warm_up, None, progress)
    rule = SetDecisions(model.policy, c.persistence, threads=c.threads)
    curve = [{"timesteps": 0, **validation_point(rule, recorded), "mean_return": None}]
    best, best_state = curve[0]["score"], copy.deepcopy(model.policy.state_dict())
    every, start = max(c.timesteps // c.curve_points, 1), model.num_timesteps
    while model.num_timesteps - start < c.timesteps:
        model.learn(every, reset_num_timesteps=False, progress_bar=progress)
        point = {"timesteps": int(model.num_timesteps - start), **validation_point(rule, recorded)}
        returns = [e["r"] for e in model.ep_info_buffer]
        point["mean_return"] = float(np.mean(returns)) if returns else None
        curve.append(point)
        if point["score"] > best:
            best, best_state = point["score"], copy.deepcopy(model.policy.state_dict())
    model.policy.load_state_dict(best_state)
    info = _card(c, command, started, recording_s, recorded, curve, model)
    info["behaviour_cloning"] = {"samples": int(len(y)), "final_loss": round(cloning_loss, 4)}
    write_checkpoint(
        out,
        {
            "format": FORMAT,
            "settings": {**asdict(c), "loops": list(c.loops)},
            "state_dict": model.policy.state_dict(),
            "teacher_sha256": weights_digest(teacher.model.state_dict()),
            "info": info,
        },
    )
    write_set_agent_card(out.with_suffix(".md"), info)
    return info


def _model(env: VecMonitor, c: SetAgentSettings, tensorboard_log: str) -> MaskablePPO:
    """MaskablePPO of settings ``c`` on the replay ``env``."""
    return MaskablePPO(
        "MlpPolicy",
        env,
        learning_rate=c.learning_rate,
        n_steps=c.n_steps,
        batch_size=c.batch_size,
        n_epochs=c.n_epochs,
        gamma=c.gamma,
        clip_range=c.clip_range,
        ent_coef=c.ent_coef,
        policy_kwargs=policy_kwargs(c),
        seed=c.seed,
        device="cpu",
        verbose=0,
        tensorboard_log=tensorboard_log,
    )


def _card(
    c: SetAgentSettings,
    command: str,
    started: float,
    recording_s: float,
    recorded: Recorded,
    curve: list[dict],
    model: Any,
) -> dict:
    chosen = max(curve, key=lambda p: p["score"])
    return {
        "kind": NAME,
        "command": command,
        "seed": c.seed,
        "settings": {**asdict(c), "loops": list(c.loops)},
        "fdigym_version": __version__,
        "training_seconds": round(time.perf_counter() - started, 1),
        "recording_seconds": round(recording_s, 1),
        "recorded_episodes": recorded.episodes(),
        "train_episodes": c.episodes,
        "seeds": recorded.seeds,
        "selected_timesteps": chosen["timesteps"],
        "validation": chosen,
        "learning_curve": curve,
        "parameters": sum(p.numel() for p in model.policy.parameters()),
    }


def write_set_agent_card(path: Path, info: dict) -> None:
    """The model card of ``ppo-sets``: what it is, the command, its measurements."""
    v = info["validation"]
    loops = ", ".join(
        f"{loop} {v[loop]['score']:.3f} (exact {v[loop]['exact']:.3f}, "
        f"{v[loop]['false_alarms_per_episode']:.3f} false alarms per episode, level "
        f"{v[loop]['threshold']:.2f})"
        for loop in info["settings"]["loops"]
    )
    lines = [
        f"# {NAME}",
        "",
        "The multi-fault track's RL agent (`fdigym.agents.rl.set_agent`): MaskablePPO learning",
        "when to add a component to the declared set, on `mlp-glr-sets`' logits and the set.",
        "",
        f"- command: `{info['command']}`",
        f"- seed: {info['seed']}; fdigym {info['fdigym_version']}",
        f"- settings: `{info['settings']}`",
        f"- training time on this machine: {info['training_seconds']} s "
        f"({info['recording_seconds']} s recording {info['recorded_episodes']} episodes)",
        f"- multi/train seeds: training {info['seeds']['train']}, validation "
        f"{info['seeds']['validation']}; fault-free engines {info['seeds']['fault_free']}",
        f"- parameters: {info['parameters']}",
        f"- behaviour cloning: {info['behaviour_cloning']['samples']} decisions, final loss "
        f"{info['behaviour_cloning']['final_loss']}; then {info['settings']['critic_warm_up']} "
        "decisions of the critic alone, then fine-tuning",
        f"- selected at {info['selected_timesteps']} decisions of fine-tuning (0: the cloned "
        f"policy): validation score "
        f"{v['score']:.3f}; per loop {loops}",
        "",
        "| decisions | validation score | " + " | ".join(info["settings"]["loops"]) + " |",
        "|---|---|" + "---|" * len(info["settings"]["loops"]),
    ]
    for p in info["learning_curve"]:
        per_loop = " | ".join(f"{p[loop]['score']:.3f}" for loop in info["settings"]["loops"])
        lines.append(f"| {p['timesteps']} | {p['score']:.3f} | {per_loop} |")
    path.write_text("\n".join(lines) + "\n")


def settings_with(c: SetAgentSettings, **overrides: Any) -> SetAgentSettings:
    """``c`` with ``overrides`` (None: keep), as the command line gives them."""
    return replace(c, **{k: v for k, v in overrides.items() if v is not None})
