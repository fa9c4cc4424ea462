"""The benchmark's file formats as typed models (pydantic): suite files and results files.

One validation path at the boundary: :func:`validate` turns a model's first error into a
``ValueError`` that names the file, the episode or entry, the field, the bad value and what is
allowed. The JSON Schemas of both formats are published in ``docs/schemas/`` (written by
``python -m fdigym.benchmarks.formats docs/schemas``; a test checks they are current). The
env's own validators (:meth:`fdigym.envs.config.EnvConfig.from_kwargs`,
:func:`fdigym.faults.parse_faults`) check env kwargs and faults, so those rules live once.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeFloat,
    PositiveFloat,
    StrictInt,
    ValidationError,
    field_validator,
    model_validator,
)

from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.task import Task
from fdigym.faults import Fault, parse_faults
from fdigym.isolation import FalseAlarmSpec, Family
from fdigym.metrics import CLASSES, DEFAULT_DEADLINE_S, Outcome

ENV_ID = "fdigym/GE21-v0"
#: The env of the multi-fault track's suites.
MULTI_ENV_ID = "fdigym/GE21Multi-v0"
RESULTS_SCHEMA = "fdigym.results/4"
Component = Literal[COMPONENTS]  # type: ignore[valid-type]
OutcomeLabel = Literal[tuple(o.label for o in Outcome)]  # type: ignore[valid-type]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EpisodeOptions(_Strict):
    """An episode's reset options (what they leave open, its seed draws)."""

    operating_point: float | None = Field(None, ge=1.0, le=9.0)
    deterioration: float | None = Field(None, ge=0.0, le=1.0)
    faults: list[dict[str, Any]] | None = None

    @field_validator("faults")
    @classmethod
    def _faults(cls, faults: list[dict] | None) -> list[Fault] | None:
        # the validated model holds the faults as the env's Fault objects: parsed here, once
        return None if faults is None else parse_faults(faults, COMPONENTS)


class EpisodeSpec(_Strict):
    """One fully specified episode of a suite."""

    seed: StrictInt = Field(ge=0)
    options: EpisodeOptions = Field(default_factory=EpisodeOptions)


class EnvSpec(_Strict):
    """The env of a suite: its id and kwargs."""

    id: Literal["fdigym/GE21-v0", "fdigym/GE21Multi-v0"]
    kwargs: dict[str, Any] = Field(default_factory=dict)

    @field_validator("kwargs")
    @classmethod
    def _kwargs(cls, kwargs: dict) -> dict:
        Task(kwargs)
        return kwargs


class SuiteFile(_Strict):
    """A suite file: ``{"name", "env": {"id", "kwargs"}, "deadline_s", "false_alarms",
    "episodes"}``; ``false_alarms`` (optional) states the suite's false-alarm target and its
    calibration (:class:`fdigym.isolation.FalseAlarmSpec`'s fields, the others the
    benchmark's)."""

    name: str = Field(min_length=1)
    env: EnvSpec
    deadline_s: float = Field(DEFAULT_DEADLINE_S, gt=0, allow_inf_nan=False, strict=True)
    false_alarms: dict[str, Any] | None = None
    episodes: list[EpisodeSpec] = Field(min_length=1)

    @field_validator("false_alarms")
    @classmethod
    def _false_alarms(cls, spec: dict | None) -> dict | None:
        if spec is not None:
            FalseAlarmSpec.from_dict(spec)
        return spec


class EpisodeColumns(_Strict):
    """An entry's per-episode records, one list per column, in suite order."""

    outcome: list[OutcomeLabel]
    declared: list[Component | None]
    delay: list[NonNegativeFloat | None]
    t_end: list[NonNegativeFloat]
    #: The limits' own columns: the likelihood ratio against no fault, the log posterior odds
    #: of the chosen component against the true one (None where fault free), the isolation SNR.
    statistic: list[float] | None = None
    log_odds: list[NonNegativeFloat | None] | None = None
    snr: list[NonNegativeFloat | None] | None = None

    @model_validator(mode="after")
    def _equal_lengths(self) -> EpisodeColumns:
        lengths = {k: len(v) for k, v in self if v is not None}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"columns of unequal lengths {lengths}")
        return self


class Metrics(BaseModel):
    """The metrics every consumer reads (more are kept as they are)."""

    model_config = ConfigDict(extra="allow")

    episodes: StrictInt = Field(ge=0)
    balanced_accuracy: float | None
    score: float | None
    false_alarm_rate: float | None
    recall: dict[str, float | None]
    confusion: list[list[StrictInt]]

    @field_validator("recall")
    @classmethod
    def _classes(cls, recall: dict) -> dict:
        if sorted(recall) != sorted(CLASSES):
            raise ValueError(f"recall must have the classes {list(CLASSES)}")
        return recall


class About(BaseModel):
    """What the board shows of an entry besides its results
    (:func:`fdigym.isolation.describe`)."""

    model_config = ConfigDict(extra="allow")

    family: Literal[tuple(f.value for f in Family)]  # type: ignore[valid-type]
    code: str
    parameters: StrictInt | None = Field(default=None, ge=0)
    training_episodes: StrictInt | None = Field(default=None, ge=0)
    training_seconds: float | None = Field(default=None, ge=0)
    weights: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    card: str | None = None


class Entry(BaseModel):
    """One isolator's (or bound's) entry: ``ok`` or ``bound`` with metrics and episodes, or
    ``failed`` with its error."""

    model_config = ConfigDict(extra="allow")

    status: Literal["ok", "failed", "bound"]
    metrics: Metrics | None = None
    episodes: EpisodeColumns | None = None
    error: str | None = None
    #: ``computed`` in the run that wrote the file, ``kept`` from an earlier one (metrics
    #: recomputed from its episodes, equal), ``corrected`` (recomputed, they differed),
    #: ``shipped`` with the package (a random sample of its episodes, run again, gave the
    #: same records: ``verified_episodes``), ``recorded`` with a seed sweep (read where the
    #: weights it was made with are installed).
    origin: Literal["computed", "kept", "corrected", "shipped", "recorded"] | None = None
    #: The entry's family, code, size, training and model card, where the run recorded them.
    about: About | None = None

    @model_validator(mode="after")
    def _complete(self) -> Entry:
        if self.status == "failed" and self.error is None:
            raise ValueError("a failed entry needs its 'error'")
        if self.status != "failed" and (self.metrics is None or self.episodes is None):
            raise ValueError(f"an entry of status {self.status!r} needs 'metrics' and 'episodes'")
        return self


class SuiteRecord(BaseModel):
    """The suite a results file belongs to."""

    model_config = ConfigDict(extra="allow")

    name: str
    digest: str = Field(pattern=r"^[0-9a-f]{64}$")
    episodes: StrictInt = Field(ge=1)
    deadline_s: PositiveFloat
    env: dict[str, Any]
    #: The suite's false-alarm specification where it states one (the benchmark's otherwise).
    false_alarms: dict[str, Any] | None = None


class ResultsFile(BaseModel):
    """A ``results.json``: one suite, its entries and bounds."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)

    schema_: Literal["fdigym.results/4"] = Field(alias="schema")
    fdigym_version: str
    suite: SuiteRecord
    #: The suite's resolved episodes (seed; operating point, age and faults), in the order of
    #: every entry's columns (files written before they were recorded have none).
    episodes: list[EpisodeSpec] | None = None
    isolators: dict[str, Entry]
    bounds: dict[str, Entry] = Field(default_factory=dict)


def _message(err: ValidationError, source: str) -> str:
    first = err.errors(include_url=False)[0]
    loc = list(first["loc"])
    where = source
    if len(loc) >= 2 and loc[0] == "episodes" and isinstance(loc[1], int):
        where, loc = f"{source}: episode {loc[1]}", loc[2:]
    elif len(loc) >= 2 and loc[0] in ("isolators", "bounds"):
        where, loc = f"{source}: entry {loc[1]!r}", loc[2:]
    field = ".".join(str(p) for p in loc)
    text = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        parent = ".".join(str(p) for p in loc[:-1])
        return f"{where}: unknown field(s) {[loc[-1]]}" + (f" in {parent!r}" if parent else "")
    if first["type"] == "missing":
        return f"{where}: field {field!r}: missing"
    value = first.get("input")
    shown = f"={value!r}" if isinstance(value, (str, int, float, bool)) or value is None else ""
    return f"{where}: field {field!r}{shown}: {text}"


def validate(model: type[BaseModel], data: object, source: str) -> BaseModel:
    """``data`` as ``model``, or ``ValueError`` naming ``source``, the field and the bad value."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: must be a JSON object, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ValueError(_message(err, source)) from None


SCHEMAS = {"suite.schema.json": SuiteFile, "results.schema.json": ResultsFile}


def json_schemas() -> dict[str, dict]:
    """The published JSON Schemas, by file name."""
    return {
        name: {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            **model.model_json_schema(),
        }
        for name, model in SCHEMAS.items()
    }


def write_schemas(folder: str | Path) -> list[Path]:
    """Write :func:`json_schemas` into ``folder``."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, schema in json_schemas().items():
        path = out / name
        path.write_text(json.dumps(schema, indent=2, sort_keys=True) + "\n")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_schemas(sys.argv[1] if len(sys.argv) > 1 else "docs/schemas"):
        print(written)
