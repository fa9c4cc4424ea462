"""The settings of each ``fdigym`` command as a dataclass (CleanRL's ``Args``): one home for
every default, read by the argument parser (:func:`add_arguments`) and handed whole to the
command's function, so the command line and the function cannot disagree. Training defaults
come from the trainers' own settings (:class:`fdigym.agents.train.ClassifierSettings`,
:class:`fdigym.agents.rl.RLSettings`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from fdigym.agents.architectures import ARCHITECTURES
from fdigym.agents.rl import RLSettings
from fdigym.agents.rl.settings import HYPERPARAMS, load_hyperparams
from fdigym.agents.train import ClassifierSettings
from fdigym.checks import integer, positive_seconds, real


def _argument(parse: Callable[[str], Any], check: Callable[..., Any], **bounds: Any) -> Any:
    """An argparse type: ``text`` parsed, then checked by the one validator of its kind
    (:mod:`fdigym.checks`), its error shown as argparse shows bad arguments."""

    def convert(text: str) -> Any:
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        try:
            return check("value", value, **bounds)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err).replace("value=", "", 1)) from None

    return convert


def _integral(text: str) -> int | float:
    number = float(text)
    return int(number) if number.is_integer() else number


#: argparse types, one per kind of number: a positive integer, a non-negative integer
#: (seeds), a positive finite number of seconds, a finite number >= 0.
positive_int = _argument(_integral, integer, low=1)
seed_argument = _argument(_integral, integer, low=0)
seconds_argument = _argument(float, positive_seconds)
non_negative_argument = _argument(float, real, low=0.0)


def seed_list(text: str) -> list[int]:
    """An argparse type: seeds as ``0-4`` (inclusive) or ``0,3,7``."""
    try:
        if "-" in text.strip("-"):
            low, high = (int(v) for v in text.split("-"))
            seeds = list(range(low, high + 1))
        else:
            seeds = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: use a range 0-4 or a list 0,3,7") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: seeds must be non-negative, at least one")
    return seeds


def option(default: Any, help: str, **argparse_kwargs: Any) -> Any:
    """A dataclass field that is also a command-line option (``--name-with-dashes``)."""
    return field(default=default, metadata={"help": help, **argparse_kwargs})


def positional(help: str, **argparse_kwargs: Any) -> Any:
    """A dataclass field that is a positional argument (optional where it has a
    ``default``: argparse's ``nargs="?"``)."""
    meta = {"help": help, "positional": True, **argparse_kwargs}
    if "default" in argparse_kwargs:
        return field(default=argparse_kwargs["default"], metadata={**meta, "nargs": "?"})
    return field(metadata=meta)


class _Once(argparse.Action):
    """A single-valued option, refused when given twice (argparse would keep the last and
    drop the first without a word: ``--suite a --suite b`` would run only ``b``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        if getattr(namespace, f"_given_{self.dest}", False):
            parser.error(f"{option_string} given twice; it takes one value")
        setattr(namespace, f"_given_{self.dest}", True)
        setattr(namespace, self.dest, values)


def add_arguments(parser: argparse.ArgumentParser, config: type) -> None:
    """Add one argument per field of the dataclass ``config`` to ``parser``."""
    for f in fields(config):
        meta = dict(f.metadata)
        if meta.pop("positional", False):
            parser.add_argument(f.name, **meta)
            continue
        flag = "--" + f.name.replace("_", "-")
        if f.default is False:
            parser.add_argument(flag, action="store_true", **meta)
            continue
        if "type" not in meta and "action" not in meta and f.default not in (None, MISSING):
            meta["type"] = type(f.default)
        meta.setdefault("action", _Once)
        parser.add_argument(flag, default=f.default, dest=f.name, **meta)
    parser.set_defaults(command_config=config)


def from_namespace(ns: argparse.Namespace) -> Any:
    """The command's config dataclass from parsed arguments."""
    config = ns.command_config
    return config(**{f.name: getattr(ns, f.name) for f in fields(config)})


@dataclass
class SimulateArgs:
    """``fdigym simulate``."""

    operating_point: float = option(
        9.0, "1..9 (9 = take-off)", type=_argument(float, real, low=1.0, high=9.0)
    )
    duration: float = option(10.0, "seconds (default 10)", type=seconds_argument)
    dt: float = option(0.02, "sample time in seconds", type=seconds_argument)
    noise: float = option(0.0, "sensor and servo noise std", type=non_negative_argument)
    seed: int = option(0, "noise seed", type=seed_argument)
    fault: str | None = option(
        None,
        'JSON list of fault dicts, e.g. \'[{"component": "A8", "shape": "bias", '
        '"magnitude": -0.05, "onset": 1.0}]\' (default: -10 %% WF36 ramp)',
    )


@dataclass
class CalibrationArgs:
    """``fdigym calibration`` (no options)."""


@dataclass
class BenchArgs:
    """``fdigym bench``."""

    suite: str | None = option(
        None,
        "run one suite: paper, standard/train, standard/test, shift, nominal, standard/dev, "
        "shift/dev (the development suites for design choices), or a suite JSON "
        "path (default: the board of standard/test, shift, paper and nominal); with "
        "--track multi one of multi/test, multi/shift, multi/paper, multi/nominal, multi/dev, "
        "multi/train",
    )
    track: str = option(
        "single",
        "single: the single-fault board (default); multi: the multi-fault track (every "
        "entry on multi/test, multi/shift, multi/paper and multi/nominal, scored as "
        "declared sets)",
        choices=["single", "multi"],
    )
    isolator: list[str] | None = option(
        None,
        "built-in name, fdigym.isolators entry point or module:Class (modules in the current "
        "directory are found, as python -m finds them; repeatable; default: every built-in)",
        action="append",
        metavar="NAME",
    )
    model: list[str] | None = option(
        None,
        "a checkpoint written by fdigym train (classifier or RL agent), or a stable-baselines3 "
        "/ sb3-contrib zip (and its sidecar, where it has one; loaded without unpickling; "
        "repeatable; with no "
        "--isolator, only the models run)",
        action="append",
        metavar="PATH",
    )
    training_seeds: bool = option(
        False,
        "also compute the shipped replicas of the learned entries trained with other seeds "
        "(without it, the board reads their records shipped with fdigym where their weights "
        "are the installed ones; either way it shows each learned entry's spread over seeds)",
    )
    recompute_all: bool = option(
        False,
        "compute everything: with --isolator or --model on the board, the built-in entries "
        "too, instead of reading the results shipped with fdigym (verified on a sample of "
        "their episodes); on the board, the training-seed replicas too",
    )
    out: str = option("runs/bench", "report folder (default runs/bench)")
    force: bool = option(False, "rerun isolators done earlier")
    no_progress: bool = option(False, "no progress bars")
    time_limit: float = option(
        1800.0,
        "seconds per isolator (and per bound) before it is recorded as failed",
        type=seconds_argument,
    )
    no_bounds: bool = option(False, "skip the limits (computed once per suite)")
    quick: bool = option(
        False,
        "score the --isolator / --model entries in memory on the first 700 episodes of "
        "standard/dev (or on --suite): no shipped entries, references, files or plots; a "
        "score in seconds",
    )
    chunk: int | None = option(
        None,
        "episodes per vector env (default 4096); the outcomes do not depend on it",
        type=positive_int,
    )
    executor: str = option(
        "local",
        "local: a worker process per isolator (default); ray: tasks of (isolator, chunk of "
        "episodes) on Ray (pip install 'fdigym[ray]')",
        choices=["local", "ray"],
    )
    address: str | None = option(None, "Ray cluster address (default: start a local instance)")
    workers: int | None = option(
        None,
        "isolators run at once (local) or CPUs of the local Ray instance (default: the "
        "machine's cores)",
        type=positive_int,
    )


@dataclass
class CheckArgs:
    """``fdigym check``."""

    isolator: str | None = positional(
        "built-in name, fdigym.isolators entry point or module:Class (or give --model)",
        default=None,
    )
    model: str | None = option(
        None,
        "a checkpoint written by fdigym train, or a stable-baselines3 / sb3-contrib zip",
        metavar="PATH",
    )


@dataclass
class ReproduceArgs:
    """``fdigym reproduce``."""

    what: str = positional("what to reproduce", choices=["all", "tables", "figures"])
    out: str = option("runs/reproduce", "output folder")


@dataclass
class TrainArgs:
    """``fdigym train``."""

    what: str = positional(
        "one classifier, one RL agent, the multi-fault track's classifier or RL agent, or "
        "every shipped model",
        choices=["classifier", "rl", "multi-label", "rl-sets", "pretrained"],
    )
    kind: str = option("mlp-gpv", "classifier family", choices=list(ARCHITECTURES))
    algo: str = option("ppo", "RL algorithm", choices=["ppo", "dqn"])
    config: str | None = option(
        None,
        "RL: a hyperparameter file in the style of RL Zoo's (default: the shipped entries', "
        "agents/rl/hyperparams.yml)",
    )
    entry: str | None = option(
        None, "RL: the entry of the hyperparameter file (default: its only one, or --algo)"
    )
    episodes: int | None = option(
        None,
        "standard/train episodes (classifiers; default: the family's settings)",
        type=positive_int,
    )
    epochs: int | None = option(
        None, "epochs at most (classifiers; default: the family's)", type=positive_int
    )
    time_limit: float | None = option(
        None,
        "seconds of optimisation at most (classifiers; default: the family's)",
        type=seconds_argument,
    )
    validation_episodes: int | None = option(
        None, "validation episodes (classifiers; default: the family's)", type=positive_int
    )
    calibration_episodes: int | None = option(
        None,
        "fault-free episodes that set the threshold (classifiers; default: the family's)",
        type=positive_int,
    )
    timesteps: int | None = option(
        None,
        "RL decisions (each action_repeat samples; default: the algorithm's or rl-sets' settings)",
        type=positive_int,
    )
    seed: int = option(0, "training seed", type=seed_argument)
    seeds: list[int] | None = option(
        None,
        "a sweep over seeds, 0-4 or 0,3,7: one model and card per seed (<out stem>-seed<k>)",
        type=seed_list,
    )
    executor: str = option(
        "local",
        "where a sweep's trials run: local (one after the other) or ray (Ray Tune trials)",
        choices=["local", "ray"],
    )
    out: str | None = option(
        None, "checkpoint path (a folder for pretrained; default: runs/models/<kind>.pt)"
    )
    no_progress: bool = option(False, "no progress bars")

    def classifier_settings(self, seed: int | None = None) -> ClassifierSettings:
        """The classifier's training settings from these arguments."""
        return ClassifierSettings.for_kind(
            self.kind,
            episodes=self.episodes,
            epochs=self.epochs,
            time_limit_s=self.time_limit,
            validation_episodes=self.validation_episodes,
            calibration_episodes=self.calibration_episodes,
            seed=self.seed if seed is None else seed,
        )

    @property
    def rl_entry(self) -> str:
        """The RL entry trained: ``--entry``, else the hyperparameter file's only entry,
        else ``--algo``'s."""
        if self.entry is not None:
            return self.entry
        entries = load_hyperparams(self.config) if self.config else {}
        return next(iter(entries)) if len(entries) == 1 else self.algo

    def rl_settings(self, seed: int | None = None) -> RLSettings:
        """The RL agent's training settings from these arguments."""
        return RLSettings.of_entry(
            self.rl_entry,
            config=self.config or HYPERPARAMS,
            timesteps=self.timesteps,
            seed=self.seed if seed is None else seed,
        )


@dataclass
class PerfArgs:
    """``fdigym perf``."""

    out: str = option("runs/perf", "output folder")
    quick: bool = option(False, "short timings (a smoke run)")
