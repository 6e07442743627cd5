"""Checkpoints: save, load and resume a policy (docs/model.md §5).

A checkpoint is SB3's own zip (``model.save``) plus a member ``flockctl.json`` that records
what the policy was trained for: algorithm, control structure, observation layout, and N for
``central`` (whose network size depends on it). Loading compares that record with the run's
config first, so an A2C checkpoint is never silently flown as a PPO policy. The zip is loaded
without ever touching its ``data`` member, which holds cloudpickled objects: the model is
built from the config and only the ``*.pth`` tensors are read, with
``torch.load(weights_only=True)``. A run's periodic checkpoints (``ckpt_<steps>.zip``, with
an off-policy learner's replay buffer beside them) are what ``train --resume`` continues from.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
import warnings
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from flockctl import __version__
from flockctl.config import Config
from flockctl.config.schema import ALGORITHMS
from flockctl.errors import UserError
from flockctl.sim.layout import layout_name
from flockctl.sim.params import obstacle_features

LAYOUT_MEMBER = "flockctl.json"
"""Zip member of a checkpoint that records what the policy was trained for."""


class CheckpointError(UserError):
    """A checkpoint is missing, truncated, or does not fit the config."""


class LayoutMismatch(CheckpointError):
    """A checkpoint was trained for another algorithm, structure, observation or N."""


@dataclass(frozen=True)
class PolicyLayout:
    """What a policy was trained for; a checkpoint loads only into the same layout."""

    algo: str
    control: str
    observation: str
    """Observation layout, e.g. ``paper-15`` (``flockctl.sim.layout.layout_name``)."""
    n_drones: int | None
    """N for ``central`` (its network size depends on it); None for ``shared``."""
    squashed: bool = False
    """Whether the actions are tanh-squashed (the same weights fly another law otherwise);
    a checkpoint that does not say was saved before PPO and A2C could squash: False there."""

    @classmethod
    def of(cls, cfg: Config) -> PolicyLayout:
        """The layout a policy built from ``cfg`` has."""
        central = cfg.env.control == "central"
        obs = cfg.env.obs
        features = obstacle_features(cfg.env, cfg.scenario)
        observation = layout_name(obs.frame, features, obs.wind, obs.beams, obs.stall)
        n = cfg.env.n_drones if central else None
        return cls(cfg.agent.algo, cfg.env.control, observation, n, cfg.agent.squashed)

    def describe(self) -> str:
        """E.g. ``a2c, central control, N = 9, observation paper-15``."""
        n = f", N = {self.n_drones}" if self.n_drones is not None else ""
        spec = ALGORITHMS.get(self.algo)
        on_policy = spec is not None and spec.on_policy
        squash = ", squashed actions" if self.squashed and on_policy else ""
        return f"{self.algo}{squash}, {self.control} control{n}, observation {self.observation}"


def save_checkpoint(model: BaseAlgorithm, path: Path, cfg: Config) -> None:
    """``model.save`` with the layout record, to a temporary file, then rename: a crash never
    leaves half a zip under the final name."""
    tmp = path.with_name(path.stem + ".tmp.zip")
    model.save(tmp)
    record = {
        **asdict(PolicyLayout.of(cfg)),
        "timesteps": int(model.num_timesteps),
        "flockctl": __version__,
    }
    with zipfile.ZipFile(tmp, "a") as z:
        z.writestr(LAYOUT_MEMBER, json.dumps(record, indent=2))
    os.replace(tmp, path)


def read_layout(path: Path) -> PolicyLayout | None:
    """The layout a checkpoint records; None for a checkpoint saved without one."""
    try:
        with zipfile.ZipFile(path) as z:
            if LAYOUT_MEMBER not in z.namelist():
                return None
            record = json.loads(z.read(LAYOUT_MEMBER))
        algo = str(record["algo"])
        return PolicyLayout(
            algo,
            str(record["control"]),
            str(record["observation"]),
            record.get("n_drones"),
            bool(record.get("squashed", algo in ALGORITHMS and ALGORITHMS[algo].squashes)),
        )
    except (zipfile.BadZipFile, OSError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({exc})") from None


def fit_observation(cfg: Config, path: Path) -> Config:
    """``cfg`` with ``env.obs.obstacles: auto`` turned on for a checkpoint trained with
    obstacle features, so such a policy flies an open world (its features then read "none in
    range"). A checkpoint without them in an obstacle world is not flown blind: ``auto``
    stays on and ``load_weights`` refuses it in one sentence naming both layouts
    (``env.obs.obstacles=false`` flies it blind on purpose). An explicit true/false is left
    alone."""
    trained = read_layout(path) if path.is_file() else None
    if trained is None or cfg.env.obs.obstacles != "auto":
        return cfg
    wants = "+obstacles" in trained.observation
    if not wants or obstacle_features(cfg.env, cfg.scenario):
        return cfg
    obs = cfg.env.obs.model_copy(update={"obstacles": wants})
    return cfg.model_copy(update={"env": cfg.env.model_copy(update={"obs": obs})})


# What torch.load(weights_only=True) and zipfile raise on a file that is not a clean checkpoint
# (a pickle payload in a .pth member raises UnpicklingError: refused, never run).
_LOAD_ERRORS = (
    zipfile.BadZipFile,
    EOFError,
    RuntimeError,
    OSError,
    pickle.UnpicklingError,
    ValueError,
    KeyError,
    TypeError,
    AttributeError,
)


def load_weights(model: BaseAlgorithm, path: Path, cfg: Config) -> None:
    """Load a checkpoint's tensors into ``model`` (built from ``cfg``); no code from the file
    runs.

    Raises ``CheckpointError`` naming the file when it is missing, truncated, trained for
    another layout (algorithm, control structure, observation, N) or its tensors do not fit.
    """
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    trained, wanted = read_layout(path), PolicyLayout.of(cfg)
    if trained is not None and trained != wanted:
        raise LayoutMismatch(
            f"checkpoint {path} was trained for {trained.describe()}; "
            f"this config asks for {wanted.describe()}"
        )
    try:
        with zipfile.ZipFile(path) as z, warnings.catch_warnings():
            # A foreign pickle protocol makes torch warn before it refuses the file.
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            names = [n for n in z.namelist() if n.endswith(".pth")]
            params = {
                n[: -len(".pth")]: torch.load(
                    io.BytesIO(z.read(n)), map_location="cpu", weights_only=True
                )
                for n in names
            }
    except _LOAD_ERRORS as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({detail})") from None
    extra = params.pop("pytorch_variables", {})
    if "policy" not in params:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupt (no policy weights in it)"
        )
    try:
        model.set_parameters(params, exact_match=True, device="cpu")
    except _LOAD_ERRORS as exc:
        first = str(exc).strip().splitlines() or [type(exc).__name__]
        detail = next((ln.strip() for ln in first if "size mismatch" in ln), first[0])
        raise CheckpointError(
            f"checkpoint {path} does not fit this config: {detail} "
            "(trained with another env.n_drones, observation frame or network?)"
        ) from None
    for name, value in extra.items() if isinstance(extra, dict) else ():
        target = getattr(model, name, None)
        if isinstance(target, torch.Tensor) and isinstance(value, torch.Tensor):
            with torch.no_grad():
                target.copy_(value)


CKPT = re.compile(r"ckpt_(\d+)\.zip$")
BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def checkpoints(folder: Path) -> list[tuple[int, Path]]:
    """``(timesteps, path)`` of every finished periodic checkpoint in ``folder``, oldest first
    (an unfinished ``ckpt_….tmp.zip`` is not one)."""
    found = [(int(m.group(1)), p) for p in folder.glob("ckpt_*.zip") if (m := CKPT.search(p.name))]
    return sorted(found)


def save_state(model: BaseAlgorithm, folder: Path, cfg: Config, keep: int | None = None) -> Path:
    """Checkpoint ``model`` as ``folder/ckpt_<timesteps>.zip``, atomically; keep the newest
    ``keep`` (default ``train.keep_checkpoints``) and delete older ones and unfinished saves.

    Off-policy agents also get their replay buffer as plain arrays (``.npz``, no pickle).
    """
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"ckpt_{model.num_timesteps:012d}.zip"
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        buf = model.replay_buffer
        tmp = path.with_suffix(".buffer.tmp.npz")
        arrays = {k: getattr(buf, k) for k in BUFFER_FIELDS if getattr(buf, k, None) is not None}
        np.savez(tmp, pos=buf.pos, full=buf.full, **arrays)
        tmp.replace(path.with_suffix(".buffer.npz"))
    save_checkpoint(model, path, cfg)  # last: a zip whose buffer is missing is never newest
    _prune(folder, cfg.train.keep_checkpoints if keep is None else keep)
    return path


def _prune(folder: Path, keep: int) -> None:
    """Delete all but the newest ``keep`` checkpoints (with their buffers) and any unfinished
    save: this process is the folder's only writer, so a ``.tmp`` file is a dead save's."""
    for _, old in checkpoints(folder)[:-keep]:
        old.unlink(missing_ok=True)
        old.with_suffix(".buffer.npz").unlink(missing_ok=True)
    for tmp in [*folder.glob("*.tmp.zip"), *folder.glob("*.tmp.npz")]:
        tmp.unlink(missing_ok=True)


def restore(model: BaseAlgorithm, folder: Path, cfg: Config) -> int:
    """Load the newest checkpoint that loads; set the timestep counter; returns it.

    A checkpoint that fails to load (half written, corrupt) is skipped with a warning; one
    trained for another layout is an error (resuming it would train something else).
    """
    for steps, path in reversed(checkpoints(folder)):
        try:
            load_weights(model, path, cfg)
        except LayoutMismatch:
            raise
        except CheckpointError as exc:
            warnings.warn(f"skipping {path.name}: {exc}", stacklevel=2)
            continue
        model.num_timesteps = steps
        buffer_file = path.with_suffix(".buffer.npz")
        if isinstance(model, OffPolicyAlgorithm) and buffer_file.exists():
            with np.load(buffer_file) as data:
                buf = model.replay_buffer
                assert buf is not None
                for k in BUFFER_FIELDS:
                    if k in data:
                        setattr(buf, k, data[k])
                buf.pos, buf.full = int(data["pos"]), bool(data["full"])
        return steps
    raise CheckpointError(f"no checkpoint under {folder} loads: nothing to resume from")
