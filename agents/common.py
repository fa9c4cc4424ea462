"""Glue shared by the classifiers and the RL agents: the base of every trained isolator
(:class:`TrainedIsolator`: its task, checkpoint, model card, inference threads and
calibration on the first reset), checkpoint files (one way to write them, with a SHA-256 of
the weights and one of the whole checkpoint, header included, and one way to read them:
``weights_only=True``, format and both checksums checked, errors naming the file and the
reason) and torch's thread count for inference."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from fdigym.cache import file_digest
from fdigym.checks import integer
from fdigym.envs.task import Task
from fdigym.isolation import Family


def weights_digest(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor of a state dict: its name, dtype, shape and bytes."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().to("cpu").contiguous()
        digest.update(name.encode())
        digest.update(str(tensor.dtype).encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


#: The packages whose code a learned isolator's calibration runs
#: (:func:`fdigym.isolation.calibrated`): the env, the GLR streams some families read, agents.
CALIBRATION_CODE = ("fdigym.envs", "fdigym.baselines", "fdigym.agents")

#: The families of the shipped models, by the names they are loaded under.
SHIPPED_CLASSIFIERS = ("mlp-gpv", "cnn-raw", "tcn-both", "mlp-innov", "minirocket-raw", "mlp-glr")
SHIPPED_AGENTS = ("ppo", "dqn", "ppo-scratch")
SHIPPED = SHIPPED_CLASSIFIERS + SHIPPED_AGENTS
#: The shipped models of the multi-fault track: its classifier
#: (:mod:`fdigym.agents.multi_label`) and its RL agent (:mod:`fdigym.agents.rl.set_agent`).
SHIPPED_SET_CLASSIFIERS = ("mlp-glr-sets",)
SHIPPED_SET_AGENTS = ("ppo-sets",)
SHIPPED_SET_MODELS = SHIPPED_SET_CLASSIFIERS + SHIPPED_SET_AGENTS
#: Where the shipped models and their cards live (the package ``fdigym.agents.pretrained``).
PRETRAINED_FOLDER = Path(__file__).parent / "pretrained"


def model_card(model: torch.nn.Module, checkpoint: Path | None, info: dict) -> dict:
    """What the board shows of a trained model (:func:`fdigym.isolation.describe`): its
    parameters, training episodes and seconds (from its checkpoint's ``info``), the SHA-256
    of its checkpoint file (``weights``: what records made with it are checked against) and
    the model card beside the checkpoint, where there is one."""
    card = {
        "parameters": info.get("parameters") or sum(p.numel() for p in model.parameters()),
        "training_episodes": info.get("train_episodes"),
        "training_seconds": info.get("training_seconds"),
    }
    if checkpoint is not None:
        card["weights"] = file_digest(checkpoint)
        if checkpoint.with_suffix(".md").is_file():
            card["card"] = str(checkpoint.with_suffix(".md"))
    return card


class TrainedIsolator:
    """Base of the trained isolators (the classifiers, the RL agents, the multi-fault track's
    classifier and agent, SB3 models): what they share beside their decisions. A subclass
    gives :attr:`network` (the trained module the card counts), ``_start(n)`` (the rows'
    memory) and, where it calibrates, :meth:`calibrate`.

    Parameters
    ----------
    name : str
        The board's name of the entry.
    task : Task, dict or None
        What it watches (:class:`~fdigym.envs.task.Task`, or env kwargs; the env's defaults
        by default): the configuration its streams are designed for and the false-alarm
        target its threshold is calibrated for.
    threads : int
        Torch threads for inference (:func:`torch_threads` around each call).
    checkpoint : Path or None
        The file the weights were read from; its training record is :attr:`training`.
    calibrate : bool or None
        Whether the first :meth:`reset` sets :attr:`threshold` by :meth:`calibrate`; ``None``:
        where :attr:`threshold` is still ``None`` then (one set after construction stands).
    """

    family: Family = Family.LEARNED

    def __init__(
        self,
        *,
        name: str,
        task: Task | dict | None = None,
        threads: int = 1,
        checkpoint: Path | None = None,
        calibrate: bool | None = False,
    ):
        self.name = name
        self.task = Task.of(task)
        self.threads = integer("threads", threads, low=1)
        #: The checkpoint the weights were read from and its training record.
        self.checkpoint = checkpoint
        self.training: dict = {}
        self._calibration_pending = calibrate

    @property
    def network(self) -> torch.nn.Module:
        """The trained module whose parameters the model card counts."""
        raise NotImplementedError

    def model_card(self) -> dict:
        """Parameters, training and model card (:func:`model_card`)."""
        return model_card(self.network, self.checkpoint, self.training)

    def calibrate(self) -> float:
        """The threshold for the task's false-alarm target on fault-free engines of its
        configuration (cached by :func:`fdigym.isolation.calibrated`)."""
        raise NotImplementedError

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        """Start ``n_envs`` rows, after the calibration where one is pending (once: the
        calibration's own resets do not calibrate again)."""
        pending = self._calibration_pending
        if pending or (pending is None and self.threshold is None):
            self._calibration_pending = False
            self.threshold = self.calibrate()
        self._start(int(n_envs))

    def _start(self, n: int) -> None:
        raise NotImplementedError


def shipped_checkpoint(name: str, folder: str | Path | None = None) -> Path:
    """Path of a shipped checkpoint (in ``folder``, where ``fdigym train pretrained --out``
    wrote it; :data:`PRETRAINED_FOLDER` by default); ``ValueError`` when it is not there."""
    if name not in SHIPPED + SHIPPED_SET_MODELS:
        raise ValueError(
            f"no shipped model {name!r}; shipped: {list(SHIPPED + SHIPPED_SET_MODELS)}"
        )
    path = (PRETRAINED_FOLDER if folder is None else Path(folder)) / f"{name}.pt"
    if not path.is_file():
        raise ValueError(
            f"shipped model {path} is missing; regenerate with `fdigym train pretrained`"
        )
    return path


def check_family(path: str | Path, name: str | None, family: str) -> None:
    """``ValueError`` when a checkpoint of ``family`` is loaded under another family's name
    (``cnn-raw`` weights saved as ``mlp-innov.pt`` would be scored as mlp-innov)."""
    if name in SHIPPED and name != family:
        raise ValueError(
            f"{path}: a {family} checkpoint cannot be loaded under the name {name!r} (the name "
            f"of another family); load it as {family!r} or under a name of its own"
        )


#: The checksums a checkpoint carries: of its weights (a model's identity, quoted by the
#: cards of the models that read it) and of everything in it, header and weights.
DIGEST_FIELDS = ("sha256", "checkpoint_sha256")


def checkpoint_digest(data: dict[str, Any]) -> str:
    """SHA-256 over a checkpoint's every field but its checksums: the header (threshold,
    persistence, settings, card...) as canonical JSON and the weights' digest. An edited
    header value is as detectable as a flipped weight bit."""
    header = {k: v for k, v in data.items() if k not in (*DIGEST_FIELDS, "state_dict")}

    def tensor(value: object) -> str:
        if isinstance(value, torch.Tensor):
            return weights_digest({"tensor": value})
        raise TypeError(f"a checkpoint header holds a {type(value).__name__}")

    text = json.dumps(header, sort_keys=True, separators=(",", ":"), default=tensor)
    digest = hashlib.sha256(text.encode())
    digest.update(weights_digest(data["state_dict"]).encode())
    return digest.hexdigest()


def write_checkpoint(path: str | Path, data: dict[str, Any]) -> None:
    """Save ``data`` (plain values and tensors, with a ``state_dict``), the SHA-256 of its
    weights and that of the whole checkpoint."""
    body = {k: v for k, v in data.items() if k not in DIGEST_FIELDS}
    sealed = {**body, "sha256": weights_digest(data["state_dict"])}
    sealed["checkpoint_sha256"] = checkpoint_digest(sealed)
    torch.save(sealed, Path(path))


def read_checkpoint(path: str | Path, fmt: str, what: str) -> dict[str, Any]:
    """Load a checkpoint of format ``fmt`` (``weights_only=True``) and check its weights
    against their SHA-256.

    Raises
    ------
    ValueError
        For a missing, truncated, corrupt, foreign or tampered file, naming it and the reason.
    """
    path = Path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except Exception as err:  # torch raises many types for corrupt or unsafe files
        first = str(err).splitlines()[0][:200] if str(err) else ""
        raise ValueError(
            f"{path}: not a loadable fdigym checkpoint ({type(err).__name__}: {first})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(
            f"{path}: not an fdigym {what} checkpoint (format {found!r}, expected {fmt!r})"
        )
    if not isinstance(data.get("state_dict"), dict):
        raise ValueError(f"{path}: checkpoint field 'state_dict' is missing")
    expected = data.get("sha256")
    if not isinstance(expected, str):
        raise ValueError(
            f"{path}: checkpoint has no SHA-256 of its weights; regenerate it with `fdigym train`"
        )
    actual = weights_digest(data["state_dict"])
    if actual != expected:
        raise ValueError(
            f"{path}: weights do not match their SHA-256 (file damaged or "
            f"edited): {actual[:12]}... != {expected[:12]}..."
        )
    sealed = data.get("checkpoint_sha256")
    if not isinstance(sealed, str):
        raise ValueError(
            f"{path}: checkpoint has no SHA-256 of its header (written by an earlier fdigym, "
            "whose checksum covered only the weights); regenerate it with `fdigym train`"
        )
    try:
        whole = checkpoint_digest(data)
    except TypeError as err:
        raise ValueError(f"{path}: checkpoint header is not plain data ({err})") from None
    if whole != sealed:
        raise ValueError(
            f"{path}: checkpoint header does not match its SHA-256 (a field such as the "
            f"threshold or the settings was edited, or the file is damaged): "
            f"{whole[:12]}... != {sealed[:12]}..."
        )
    return data


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the body on ``threads`` torch threads and restore the count after."""
    before = torch.get_num_threads()
    if threads != before:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        if threads != before:
            torch.set_num_threads(before)
