"""Benchmark suites as data: fixed lists of fully specified episodes, reproducible from seeds.

A suite is the JSON shape ``{"name": ..., "env": {"id": "fdigym/GE21-v0", "kwargs": {...}},
"episodes": [{"seed": 7, "options": {...the env's reset options...}}, ...]}``. Built-ins:

* ``paper``: the conditions of Sec. 6.3 (OP9 and OP8.5, open loop, noise free): ramp biases
  of -1, -2, -5, -10 % (1 s ramp) and 10 % sines (2 s period) on every component, -5 % ramps
  halfway between OP8 and OP9, fault-free episodes.
* ``standard/train`` and ``standard/test``: the GE21-v0 defaults (closed loop, noise), ops in
  [3, 9], shapes bias, ramp, sine and drift, stratified over the six components and
  fault-free episodes (one in seven). Magnitudes are log-uniform from half of each
  component's smallest detectable fault (a 5-sigma shift of the GPV per sample for the
  default noise, :func:`fdigym.envs.episodes.noise_limited_magnitudes`) up to 10 %, so both
  the noise-limited and the nonlinearity-limited regime are covered. Train and test seeds
  are disjoint ranges.
* ``standard/dev`` and ``shift/dev``: the generators of ``standard/test`` and ``shift`` on
  seeds of their own, for design choices; the board's suites only report.
* ``shift``: what ``standard/train`` never shows: open loop, twice the noise, ops in [1, 3),
  deteriorated engines (0.3-1), stuck and dead components (a stuck actuator seizes 5-15 %
  away from its trim: held at its constant open-loop command it would have no effect),
  10-20 % biases and fast sines.
* ``multi/train``, ``multi/dev``, ``multi/test``, ``multi/shift`` and ``multi/paper``: the
  multi-fault track's suites on ``fdigym/GE21Multi-v0`` (:mod:`fdigym.envs.multi_episodes`):
  fault-free episodes, single faults and pairs of every kind, simultaneous and staggered,
  under the conditions of ``standard``, of ``shift`` and of the paper; ``multi/nominal``,
  the episodes of ``nominal`` on that env (every entry's false alarms on the track).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdigym import PAPER_KWARGS
from fdigym.benchmarks.formats import ENV_ID, MULTI_ENV_ID, SuiteFile, validate
from fdigym.checks import parse_json, shorten
from fdigym.envs.config import RESET_OPTION_KEYS, EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.episodes import (
    SHIFT_ENV_KWARGS,
    nominal_options,
    shift_options,
    standard_options,
)
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.multi_env import check_multi_kwargs
from fdigym.envs.multi_episodes import multi_options, multi_paper_options, multi_shift_options
from fdigym.envs.task import Task
from fdigym.isolation import FalseAlarmSpec
from fdigym.metrics import DEFAULT_DEADLINE_S
from fdigym.splits import SEED_RANGES

#: The env kwargs of ``paper`` and ``multi/paper``: the paper's conditions, faults given.
PAPER_SUITE_KWARGS = {k: v for k, v in PAPER_KWARGS.items() if k != "fault_distribution"}


@dataclass(frozen=True)
class SuiteDeclaration:
    """Everything that makes a built-in suite, in one place.

    A seeded suite draws ``size`` episodes from ``generator(seed, index)`` (their reset
    options) on consecutive seeds from the start of ``SEED_RANGES[seeds]``; a designed suite
    lists its cases (``design()``: reset options, seeded ``0, 1, ...``), each chosen, scored
    exactly and shown case by case. Both run on ``env_id`` with ``env_kwargs``."""

    name: str
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    env_id: str = ENV_ID
    size: int = 0
    seeds: str = ""
    generator: Callable[[int, int], dict] | None = None
    design: Callable[[], list[dict]] | None = None

    @property
    def designed(self) -> bool:
        """Whether its episodes are a fixed design (each case chosen), not a sample."""
        return self.design is not None

    def build(self, size: int | None = None) -> Suite:
        """The suite (``size``: the first episodes of a seeded one)."""
        if self.design is not None:
            episodes = [{"seed": k, "options": o} for k, o in enumerate(self.design())]
        else:
            start = SEED_RANGES[self.seeds][0]
            n = self.size if size is None else int(size)
            episodes = [
                {"seed": start + k, "options": self.generator(start + k, k)} for k in range(n)
            ]
        return Suite(self.name, dict(self.env_kwargs), episodes, env_id=self.env_id)


def _paper_cases() -> list[dict]:
    """Sec. 6.3's cases: ramp biases of -1, -2, -5, -10 % at OP9 and -5 % at OP8.5 (1 s
    ramps), 10 % sines (2 s period) at OP9, on every component; fault-free at both points."""
    ramp = {"shape": "ramp", "onset": 1.0, "ramp_time": 1.0}
    sine = {"shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0}
    cases = [
        {"operating_point": op, "faults": [{"component": c, **ramp, "magnitude": m}]}
        for op, magnitudes in ((9.0, (-0.01, -0.02, -0.05, -0.10)), (8.5, (-0.05,)))
        for c in COMPONENTS
        for m in magnitudes
    ]
    cases += [{"operating_point": 9.0, "faults": [{"component": c, **sine}]} for c in COMPONENTS]
    return cases + [{"operating_point": op, "faults": []} for op in (9.0, 8.5)]


def _declarations() -> dict[str, SuiteDeclaration]:
    shift, paper, multi = dict(SHIFT_ENV_KWARGS), dict(PAPER_SUITE_KWARGS), MULTI_ENV_ID
    found = [
        SuiteDeclaration("paper", paper, design=_paper_cases),
        SuiteDeclaration("standard/train", {}, ENV_ID, 2400, "standard/train", standard_options),
        SuiteDeclaration("standard/test", {}, ENV_ID, 2400, "standard/test", standard_options),
        SuiteDeclaration("shift", shift, ENV_ID, 1200, "shift", shift_options),
        SuiteDeclaration("nominal", {}, ENV_ID, 3000, "nominal", nominal_options),
        SuiteDeclaration("standard/dev", {}, ENV_ID, 1400, "standard/dev", standard_options),
        SuiteDeclaration("shift/dev", shift, ENV_ID, 700, "shift/dev", shift_options),
        SuiteDeclaration("multi/paper", paper, multi, design=multi_paper_options),
        SuiteDeclaration("multi/train", {}, multi, 2400, "multi/train", multi_options),
        SuiteDeclaration("multi/test", {}, multi, 2100, "multi/test", multi_options),
        SuiteDeclaration("multi/shift", shift, multi, 1050, "multi/shift", multi_shift_options),
        SuiteDeclaration("multi/dev", {}, multi, 1000, "multi/dev", multi_options),
        # nominal's engines on the multi-fault env: every entry's false alarms on the track
        SuiteDeclaration("multi/nominal", {}, multi, 3000, "nominal", nominal_options),
    ]
    return {d.name: d for d in found}


#: The built-in suites, by name, in the order the docs list them.
DECLARATIONS: dict[str, SuiteDeclaration] = _declarations()
BUILTIN_SUITES: tuple[str, ...] = tuple(DECLARATIONS)
#: Episodes of each seeded built-in suite.
SUITE_SIZES: dict[str, int] = {n: d.size for n, d in DECLARATIONS.items() if not d.designed}
#: Suites whose episodes are a fixed design (each case chosen), not a sample: scored exactly,
#: never bootstrapped, and shown case by case.
DESIGNED_SUITES: frozenset[str] = frozenset(n for n, d in DECLARATIONS.items() if d.designed)
#: The suites of the board that ``fdigym bench`` runs by default.
BOARD_SUITES = ("standard/test", "shift", "paper", "nominal")
#: The suites of the multi-fault track's board (``fdigym bench --track multi``).
MULTI_BOARD_SUITES = ("multi/test", "multi/shift", "multi/paper", "multi/nominal")


#: Longest suite name (it names the report's folder, which a file system limits).
MAX_NAME_CHARS = 200


@dataclass(frozen=True)
class Suite:
    """A named, fixed list of episodes for one task.

    ``episodes`` may be given as :class:`~fdigym.envs.core.Episode` objects or as their JSON
    shape ``{"seed", "options"}`` (options may leave things to the seed); the suite holds them
    validated and fully specified, as ``Episode`` objects. ``task`` is its validated
    :class:`~fdigym.envs.task.Task` (env configuration, false-alarm target, deadline): what
    the harness hands the isolators and what the limits, the metrics and the reports read;
    ``config`` is the task's env configuration."""

    name: str
    env_kwargs: dict[str, Any]
    episodes: tuple[Episode, ...] = ()
    env_id: str = ENV_ID
    #: Seconds from onset within which a correct declaration counts for ``score``.
    deadline_s: float = DEFAULT_DEADLINE_S
    #: The false-alarm target the suite's entries are calibrated for.
    false_alarms: FalseAlarmSpec = field(default_factory=FalseAlarmSpec)
    task: Task = field(init=False, repr=False, compare=False)
    config: EnvConfig = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not 0 < len(self.name) <= MAX_NAME_CHARS:
            length = len(self.name) if isinstance(self.name, str) else "not a string"
            raise ValueError(
                f"suite name {shorten(repr(self.name), 80)} ({length} characters): a string of "
                f"1 to {MAX_NAME_CHARS} characters (it names the suite's report folder)"
            )
        if self.env_id == MULTI_ENV_ID:
            check_multi_kwargs(self.env_kwargs)
        task = Task(self.env_kwargs, self.false_alarms, self.deadline_s)
        config = task.config
        object.__setattr__(self, "deadline_s", task.deadline_s)
        object.__setattr__(self, "task", task)
        object.__setattr__(self, "config", config)
        object.__setattr__(self, "episodes", resolve_episodes(self.name, config, self.episodes))
        if self.env_id == MULTI_ENV_ID:
            crowded = next((k for k, e in enumerate(self.episodes) if len(e.faults) > 2), None)
            if crowded is not None:
                raise ValueError(
                    f"suite {self.name!r}: episode {crowded}: {len(self.episodes[crowded].faults)}"
                    " faults; a multi-fault episode holds at most two (the track's kinds are "
                    "fault free, single and pairs)"
                )

    def to_dict(self) -> dict:
        """The suite's JSON shape."""
        return {
            "name": self.name,
            "env": {"id": self.env_id, "kwargs": self.env_kwargs},
            "deadline_s": self.deadline_s,
            **(
                {}
                if self.false_alarms == FalseAlarmSpec()
                else {"false_alarms": self.false_alarms.key()}
            ),
            "episodes": [e.to_dict() for e in self.episodes],
        }

    def record(self) -> dict:
        """What a results file records of the suite (:class:`~fdigym.benchmarks.formats.
        SuiteRecord`): name, digest, size, deadline, env and a stated false-alarm target."""
        shape = self.to_dict()
        return {
            "name": self.name,
            "digest": self.digest,
            "episodes": len(self.episodes),
            "deadline_s": self.deadline_s,
            "env": shape["env"],
            **{k: v for k, v in shape.items() if k == "false_alarms"},
        }

    @property
    def digest(self) -> str:
        """SHA-256 of the canonical JSON: results of another suite never resume this one."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def resolve_episodes(
    name: str, config: EnvConfig, episodes: Sequence[Episode | Mapping]
) -> tuple[Episode, ...]:
    """A suite's episodes fully specified (:meth:`~fdigym.envs.core.Episode.resolve`): what
    each leaves open is what its seed draws in the suite's env, so what runs, what is scored
    and what the limit bounds are one episode. A fault whose onset is not inside the episode
    is refused: it would be a fault that never acts, scored as one that does."""
    resolved = []
    for k, episode in enumerate(episodes):
        try:
            if not isinstance(episode, Episode):
                episode = Episode.resolve(config, episode["seed"], episode.get("options"))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"suite {name!r}: episode {k}: {err}") from None
        late = [f.onset for f in episode.faults if f.onset >= config.episode_seconds]
        if late:
            raise ValueError(
                f"suite {name!r}: episode {k}: fault onset={late[0]!r} s is not inside the "
                f"episode (0 <= onset < episode_seconds={config.episode_seconds:g})"
            )
        resolved.append(episode)
    return tuple(resolved)


def builtin_suite(name: str, size: int | None = None) -> Suite:
    """A built-in suite by name (:data:`BUILTIN_SUITES`); ``size`` takes the first episodes
    of a seeded suite."""
    if name not in DECLARATIONS:
        raise ValueError(f"suite {name!r} is not one of {list(BUILTIN_SUITES)}")
    return DECLARATIONS[name].build(size)


def suite_from_dict(d: object, source: str = "suite") -> Suite:
    """Validate a suite's JSON shape (:class:`fdigym.benchmarks.formats.SuiteFile`); errors
    name the episode, the field and the bad value."""
    suite = validate(SuiteFile, d, source)
    episodes = [  # the faults as validated there (Fault objects): parsed once
        {"seed": e.seed, "options": {k: getattr(e.options, k) for k in RESET_OPTION_KEYS}}
        for e in suite.episodes
    ]
    return Suite(
        suite.name,
        dict(suite.env.kwargs),
        episodes,
        env_id=suite.env.id,
        deadline_s=float(suite.deadline_s),
        false_alarms=FalseAlarmSpec.from_dict(suite.false_alarms or {}),
    )


def load_suite(name_or_path: str | Path) -> Suite:
    """A built-in suite by name, or a suite JSON file by path."""
    if str(name_or_path) in BUILTIN_SUITES:
        return builtin_suite(str(name_or_path))
    path = Path(name_or_path)
    try:
        found = path.is_file()
    except OSError as err:  # a name too long for the file system, say
        found, why = False, f" ({err.strerror})"
    else:
        why = ""
    if not found:
        raise ValueError(
            f"suite {shorten(repr(str(name_or_path)), 120)} is neither a built-in "
            f"({', '.join(BUILTIN_SUITES)}) nor a file{why}"
        )
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a readable suite file ({err})") from None
    return suite_from_dict(parse_json(text, str(path)), str(path))


def save_suite(suite: Suite, path: str | Path) -> None:
    """Write a suite as JSON."""
    Path(path).write_text(json.dumps(suite.to_dict(), indent=1))
