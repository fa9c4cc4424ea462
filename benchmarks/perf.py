"""Speed benchmarks P1-P4 of the design notes (docs/DESIGN.md), measured in one run and
reported as ratios (shared machines are noisy; ratios against a reference measured in the
same run are not).

* P1: one ``fdigym/GE21-v0`` step (``raw``, ``both``) against one ``CartPole-v1`` step, both
  through ``gym.make``; targets 1.5x and 3x.
* P2: native vector env engine-steps per second at 1, 64, 1024 and 4096 engines against
  Gymnasium's ``CartPoleVectorEnv`` at the same counts (one thread); targets at 4096: 0.5x
  (``raw``) and 0.25x (``both``).
* P3: the harness over ``standard/test`` with ``gps-direction`` against stepping the same
  episodes one env at a time (measured on a subset, per episode); target 20x.
* P4: training time of each shipped learned model (from its checkpoint); target 10 min for a
  classifier, 20 min for an RL agent.
* The compute per engine-step of every built-in isolator.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import fdigym  # noqa: F401  (registers the envs)
from fdigym.benchmarks.records import machine_description
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, make_isolator
from fdigym.benchmarks.storage import write_json_atomic
from fdigym.benchmarks.suites import builtin_suite
from fdigym.envs.ge21_env import GE21Env, GE21VectorEnv
from fdigym.envs.rollout import run_episodes

COUNTS = (1, 64, 1024, 4096)
#: P1: largest step-time ratios to CartPole-v1; P2: smallest throughput ratios at 4096 engines.
P1_TARGETS = {"raw": 1.5, "both": 3.0}
P2_TARGETS = {"raw_ratio": 0.5, "both_ratio": 0.25}
#: P4: seconds of training of a shipped model, by kind.
P4_TARGET_S = {"classifier": 600.0, "rl": 1200.0}


def _best_of(fn, repeats: int = 5) -> float:
    """The smallest of ``repeats`` timings (seconds) of ``fn()``: the least disturbed one."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def single_step_us(env: gym.Env, steps: int = 1000) -> float:
    """Microseconds per ``env.step(0)``, resetting whenever an episode ends."""
    env.reset(seed=0)

    def run():
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(0)
            if terminated or truncated:
                env.reset()

    return 1e6 * _best_of(run, repeats=3) / steps


def vector_rate(venv, steps: int) -> float:
    """Engine-steps per second of a vector env stepping with action 0."""
    venv.reset(seed=0)
    actions = np.zeros(venv.num_envs, dtype=np.int64)

    def run():
        for _ in range(steps):
            venv.step(actions)

    return venv.num_envs * steps / _best_of(run, repeats=3)


def p3(subset: int = 24) -> dict:
    """Harness (vector) against one-env-at-a-time on ``standard/test`` with gps-direction."""
    suite = builtin_suite("standard/test")
    isolator = make_isolator("gps-direction", suite.task)
    isolator.reset(1)  # calibrate outside the timings
    options = [e.options for e in suite.episodes]
    start = time.perf_counter()
    run_episodes(isolator, options, seed=[e.seed for e in suite.episodes])
    vector_s = time.perf_counter() - start
    env = GE21Env(**suite.env_kwargs)
    start = time.perf_counter()
    for episode in suite.episodes[:subset]:
        obs, _ = env.reset(seed=episode.seed, options=episode.options)
        isolator.reset(1)
        done = np.ones(1, dtype=bool)
        while True:
            action = int(isolator.act(obs[None], done)[0])
            done = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    single_s = (time.perf_counter() - start) / subset * len(options)
    return {
        "episodes": len(options),
        "vector_s": vector_s,
        "single_s_extrapolated": single_s,
        "single_subset_episodes": subset,
        "ratio": single_s / vector_s,
        "target": 20.0,
    }


def p4() -> dict:
    """Training seconds of each shipped model, read from its checkpoint."""
    import torch

    from fdigym.agents.common import PRETRAINED_FOLDER
    from fdigym.agents.pretrained import AGENTS, SHIPPED

    out = {}
    for name in SHIPPED:
        path = PRETRAINED_FOLDER / f"{name}.pt"
        target = P4_TARGET_S["rl" if name in AGENTS else "classifier"]
        if path.is_file():
            info = torch.load(path, map_location="cpu", weights_only=True)["info"]
            out[name] = {
                "training_seconds": info["training_seconds"],
                "target_s": target,
                "met": info["training_seconds"] <= target,
            }
        else:
            out[name] = {"training_seconds": None, "target_s": target, "missing": True}
    return out


def isolator_costs(episodes: int = 512) -> dict:
    """Microseconds of ``act`` per engine-step of every built-in isolator (short episodes)."""
    options = [e.options for e in builtin_suite("standard/test", size=episodes).episodes]
    kwargs = {"episode_seconds": 4.0}
    out = {}
    for name in BUILTIN_ISOLATORS:
        try:
            isolator = make_isolator(name)
            isolator.reset(1)
            records = run_episodes(isolator, options, seed=0, env_kwargs=kwargs)
            out[name] = records.us_per_engine_step
        except Exception as err:  # a missing shipped model must not stop the report
            out[name] = f"failed: {type(err).__name__}: {err}"
    return out


def run_perf(out_dir: str | Path = "runs/perf", quick: bool = False) -> dict:
    """Measure P1-P4 and the isolator costs; write ``perf.json`` and ``perf.md``."""
    started = time.perf_counter()
    steps = 300 if quick else 1000
    cart = single_step_us(gym.make("CartPole-v1"), steps)
    raw = single_step_us(gym.make("fdigym/GE21-v0"), steps)
    both = single_step_us(gym.make("fdigym/GE21-v0", obs_mode="both"), steps)
    results: dict = {
        "P1": {
            "cartpole_us": cart,
            "raw_us": raw,
            "both_us": both,
            "raw_ratio": raw / cart,
            "both_ratio": both / cart,
            "targets": P1_TARGETS,
        },
        "P2": {},
    }
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    for n in COUNTS:
        reps = max(20, 4_000 // n) if not quick else 10
        cart_rate = vector_rate(CartPoleVectorEnv(num_envs=n), reps)
        row = {"cartpole_per_s": cart_rate}
        for mode in ("raw", "both"):
            rate = vector_rate(GE21VectorEnv(num_envs=n, obs_mode=mode), reps)
            row[f"{mode}_per_s"], row[f"{mode}_ratio"] = rate, rate / cart_rate
        results["P2"][str(n)] = row
    results["P2"]["targets"] = P2_TARGETS
    results["P3"] = p3(subset=6 if quick else 16)
    results["P4"] = p4()
    results["isolator_us_per_engine_step"] = isolator_costs(64 if quick else 256)
    import torch

    machine = machine_description()
    machine.update(
        torch=torch.__version__,
        torch_threads=torch.get_num_threads(),
        blas_threads={
            k: os.environ.get(k)
            for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
        },
    )
    results["machine"] = machine
    results["seconds"] = time.perf_counter() - started
    out = Path(out_dir)
    write_json_atomic(out / "perf.json", results)
    (out / "perf.md").write_text(perf_markdown(results))
    return results


def perf_markdown(r: dict) -> str:
    """The speed table of one run, with the machine described."""
    p1, p2, p3_, m = r["P1"], r["P2"], r["P3"], r["machine"]
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, "
        f"torch {m['torch']} ({m['torch_threads']} threads), BLAS thread settings "
        f"{m['blas_threads']}. Run took {r['seconds']:.0f} s.",
        "",
        "| target | measured | goal | met |",
        "|---|---|---|---|",
        f"| P1 raw step / CartPole step | {p1['raw_ratio']:.2f}x ({p1['raw_us']:.1f} us vs "
        f"{p1['cartpole_us']:.1f} us) | <= {P1_TARGETS['raw']}x | "
        f"{'yes' if p1['raw_ratio'] <= P1_TARGETS['raw'] else 'no'} |",
        f"| P1 both step / CartPole step | {p1['both_ratio']:.2f}x ({p1['both_us']:.1f} us) | "
        f"<= {P1_TARGETS['both']}x | {'yes' if p1['both_ratio'] <= P1_TARGETS['both'] else 'no'} |",
    ]
    big = p2["4096"]
    lines += [
        f"| P2 raw, 4096 engines / CartPoleVectorEnv | {big['raw_ratio']:.2f}x "
        f"({big['raw_per_s'] / 1e6:.2f} M/s vs {big['cartpole_per_s'] / 1e6:.1f} M/s) | "
        f">= {P2_TARGETS['raw_ratio']}x | "
        f"{'yes' if big['raw_ratio'] >= P2_TARGETS['raw_ratio'] else 'no'} |",
        f"| P2 both, 4096 engines | {big['both_ratio']:.2f}x ({big['both_per_s'] / 1e6:.2f} M/s)"
        f" | >= {P2_TARGETS['both_ratio']}x | "
        f"{'yes' if big['both_ratio'] >= P2_TARGETS['both_ratio'] else 'no'} |",
        f"| P3 harness vs one env at a time (gps-direction, standard/test) | "
        f"{p3_['ratio']:.0f}x ({p3_['vector_s']:.1f} s vs {p3_['single_s_extrapolated']:.0f} s, "
        f"extrapolated from {p3_['single_subset_episodes']} episodes) | >= 20x | "
        f"{'yes' if p3_['ratio'] >= 20 else 'no'} |",
    ]
    for name, row in r["P4"].items():
        if row.get("training_seconds") is None:
            lines.append(f"| P4 {name} training | missing | <= {row['target_s']:.0f} s | - |")
        else:
            lines.append(
                f"| P4 {name} training | {row['training_seconds']:.0f} s | "
                f"<= {row['target_s']:.0f} s | {'yes' if row['met'] else 'no'} |"
            )
    lines += [
        "",
        "| engines | CartPoleVectorEnv /s | raw /s | raw ratio | both /s | both ratio |",
        "|---|---|---|---|---|---|",
    ]
    for n in COUNTS:
        row = p2[str(n)]
        lines.append(
            f"| {n} | {row['cartpole_per_s']:.3g} | {row['raw_per_s']:.3g} | "
            f"{row['raw_ratio']:.3f} | {row['both_per_s']:.3g} | "
            f"{row['both_ratio']:.3f} |"
        )
    lines += ["", "| isolator | us per engine-step |", "|---|---|"]
    for name, cost in r["isolator_us_per_engine_step"].items():
        lines.append(f"| {name} | {cost if isinstance(cost, str) else f'{cost:.2f}'} |")
    return "\n".join(lines) + "\n"
