"""dtbench's HDF5 trajectory format (docs/dataset-format.md): flat arrays plus episode index.

Transitions of all episodes are stored back to back in flat arrays of length N, so that a
batch of K-step segments is one fancy index `obs[starts[:, None] + arange(K)]`. Episode
boundaries are stored twice, as D4RL's `terminals`/`timeouts` flags and as
`episode_starts`/`episode_lengths`, and loading checks that the two agree.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dtbench.envs import EnvInfo, get_env
from dtbench.errors import UserError
from dtbench.fsutil import atomic_path

FORMAT_NAME = "dtbench-trajectories"
FORMAT_VERSION = 1

# key -> (dtype, ndim); observations/actions are (N, dim), the rest (N,)
ARRAYS: dict[str, tuple[type, int]] = {
    "observations": (np.float32, 2),
    "actions": (np.float32, 2),
    "rewards": (np.float32, 1),
    "terminals": (np.bool_, 1),
    "timeouts": (np.bool_, 1),
}
OPTIONAL_ARRAYS: dict[str, tuple[type, int]] = {"next_observations": (np.float32, 2)}
INDEX_ARRAYS = ("episode_starts", "episode_lengths")
# every per-transition array, in the order a replay buffer stores them
TRANSITION_KEYS = (*ARRAYS, *OPTIONAL_ARRAYS)


@dataclass
class Trajectories:
    """A dataset in memory: flat transition arrays plus provenance attributes.

    `timeouts` marks every truncation (the 1000-step limit, or the collection budget ending
    an episode early); `terminals` marks true termination. Every episode ends with exactly
    one of the two, and no other step carries either flag.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    env_id: str
    level: str
    next_observations: np.ndarray | None = None
    attrs: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def _index(self) -> tuple[np.ndarray, np.ndarray]:
        ends = np.flatnonzero(self.terminals | self.timeouts)
        lengths = np.diff(np.concatenate([[-1], ends])).astype(np.int64)
        return (ends + 1 - lengths).astype(np.int64), lengths

    @property
    def episode_starts(self) -> np.ndarray:
        return self._index[0]

    @property
    def episode_lengths(self) -> np.ndarray:
        return self._index[1]

    @property
    def env(self) -> EnvInfo:
        return get_env(self.env_id)

    @property
    def num_transitions(self) -> int:
        return int(len(self.rewards))

    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_starts))

    @property
    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of each episode, summed in float64."""
        return np.add.reduceat(self.rewards.astype(np.float64), self.episode_starts)


def validate(t: Trajectories, source: str = "dataset") -> None:
    """Raise UserError naming the first problem: dtypes, shapes, lengths, flags, values, env."""
    env = get_env(t.env_id)
    n = len(t.rewards)
    if n == 0:
        raise UserError(f"{source} holds no transitions")
    arrays = {k: getattr(t, k) for k in ARRAYS}
    if t.next_observations is not None:
        arrays["next_observations"] = t.next_observations
    for key, arr in arrays.items():
        dtype, ndim = {**ARRAYS, **OPTIONAL_ARRAYS}[key]
        if arr.dtype != dtype:
            raise UserError(f"{source}: '{key}' has dtype {arr.dtype}, expected {np.dtype(dtype)}")
        if arr.ndim != ndim:
            raise UserError(f"{source}: '{key}' has shape {arr.shape}, expected {ndim} dims")
        if len(arr) != n:
            raise UserError(
                f"{source}: arrays have unequal lengths ('{key}' has {len(arr)}, 'rewards' has {n})"
            )
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = int(np.argmin(np.isfinite(arr).reshape(n, -1).all(axis=1)))
            raise UserError(f"{source}: '{key}' holds NaN or inf (first at row {bad})")
    for key, dim, what in (
        ("observations", env.obs_dim, "obs"),
        ("actions", env.act_dim, "action"),
        ("next_observations", env.obs_dim, "obs"),
    ):
        arr = arrays.get(key)
        if arr is not None and arr.shape[1] != dim:
            raise UserError(
                f"{source} has {what} dim {arr.shape[1]} in '{key}' but {env.env_id} expects {dim}"
            )
    if (t.terminals & t.timeouts).any():
        i = int(np.flatnonzero(t.terminals & t.timeouts)[0])
        raise UserError(f"{source}: step {i} is both a terminal and a timeout")
    if not (t.terminals[-1] or t.timeouts[-1]):
        raise UserError(f"{source}: the last episode ends with neither a terminal nor a timeout")
    if (t.episode_lengths > env.max_episode_steps).any():
        raise UserError(
            f"{source}: an episode is longer than {env.env_id}'s limit of "
            f"{env.max_episode_steps} steps"
        )


def final_observations(t: Trajectories) -> np.ndarray:
    """The observation after each episode's last step: all of next_observations that is not
    the next row's observation."""
    return t.next_observations[t.episode_starts + t.episode_lengths - 1]


def next_from_final(obs: np.ndarray, final: np.ndarray, starts, lengths) -> np.ndarray:
    """next_observations rebuilt from observations and each episode's final observation."""
    nxt = np.empty_like(obs)
    nxt[:-1] = obs[1:]
    nxt[starts + lengths - 1] = final
    return nxt


def save(t: Trajectories, path: Path | str, compress: bool = False, compact: bool = False) -> Path:
    """Validate and write `t` to `path` atomically (temporary file, then rename); with
    `compress`, the arrays are stored gzip-compressed behind HDF5's shuffle filter; with
    `compact`, next_observations is stored as `final_observations` (one row per episode)
    and rebuilt on load."""
    path = Path(path)
    validate(t, str(path))
    env = t.env
    opts = {"compression": "gzip", "compression_opts": 6, "shuffle": True} if compress else {}
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for key in ARRAYS:
            f.create_dataset(key, data=getattr(t, key), **opts)
        if t.next_observations is not None and compact:
            f.create_dataset("final_observations", data=final_observations(t), **opts)
        elif t.next_observations is not None:
            f.create_dataset("next_observations", data=t.next_observations, **opts)
        f.create_dataset("episode_starts", data=t.episode_starts)
        f.create_dataset("episode_lengths", data=t.episode_lengths)
        attrs = {
            **{k: v for k, v in t.attrs.items() if v is not None},
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "env_id": env.env_id,
            "env_name": env.name,
            "level": t.level,
            "ref_min_score": env.ref_min,
            "ref_max_score": env.ref_max,
            "ref_source": "D4RL d4rl/infos.py (gym v2 envs)",
        }
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, dict | list) else v
    return path


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, str) and v[:1] in "{[":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v


def open_hdf5(path: Path | str) -> h5py.File:
    """Open an HDF5 file for reading, with one-line errors for a missing or non-HDF5 path."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path} does not exist")
    if path.is_dir():
        raise UserError(f"{path} is a directory, not an HDF5 file")
    if not h5py.is_hdf5(path):
        raise UserError(f"{path} is not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise UserError(f"{path} cannot be read as HDF5: {e}") from None


def load(path: Path | str) -> Trajectories:
    """Read and validate a dtbench dataset."""
    path = Path(path)
    with open_hdf5(path) as f:
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
        if attrs.get("format") != FORMAT_NAME:
            hint = (
                " (it looks like D4RL's layout: run `dtbench import` first)"
                if ("observations" in f and "terminals" in f)
                else ""
            )
            raise UserError(f"{path} is not a dtbench dataset{hint}")
        version = attrs.get("format_version")
        if version != FORMAT_VERSION:
            raise UserError(
                f"{path} has format version {version}; this dtbench reads version {FORMAT_VERSION}"
            )
        for key in (*ARRAYS, *INDEX_ARRAYS):
            if key not in f:
                raise UserError(f"{path} lacks the '{key}' array")
            if not isinstance(f[key], h5py.Dataset):
                raise UserError(f"{path}: '{key}' is a group, expected an array")
        for key in ("env_id", "level"):
            if key not in attrs:
                raise UserError(f"{path} lacks the '{key}' attribute")
        data = {k: f[k][()] for k in (*ARRAYS, *OPTIONAL_ARRAYS) if k in f}
        starts, lengths = f["episode_starts"][()], f["episode_lengths"][()]
        if "final_observations" in f and "next_observations" not in f:
            final = f["final_observations"][()]
            if final.shape != (len(starts), data["observations"].shape[1]):
                raise UserError(f"{path}: 'final_observations' does not fit its episodes")
            try:
                data["next_observations"] = next_from_final(
                    data["observations"], final.astype(np.float32), starts, lengths
                )
            except IndexError:
                raise UserError(
                    f"{path}: episode_starts/episode_lengths run past the data"
                ) from None
    t = Trajectories(
        **data,
        env_id=str(attrs.pop("env_id")),
        level=str(attrs.pop("level")),
        attrs=attrs,
    )
    validate(t, str(path))
    if not (
        np.array_equal(starts, t.episode_starts) and np.array_equal(lengths, t.episode_lengths)
    ):
        raise UserError(f"{path}: episode_starts/episode_lengths disagree with the episode flags")
    return t


def summary(t: Trajectories) -> dict[str, Any]:
    """The facts `dtbench inspect --json` prints."""
    env = t.env
    rets = t.episode_returns
    skip = {"format", "format_version", "env_name", "ref_min_score", "ref_max_score", "ref_source"}
    return {
        "env_id": env.env_id,
        "env": env.name,
        "level": t.level,
        "format_version": t.attrs.get("format_version", FORMAT_VERSION),
        "transitions": t.num_transitions,
        "episodes": t.num_episodes,
        "terminals": int(t.terminals.sum()),
        "timeouts": int(t.timeouts.sum()),
        "episode_length_mean": float(t.episode_lengths.mean()),
        "return_mean": float(rets.mean()),
        "return_std": float(rets.std()),
        "return_min": float(rets.min()),
        "return_max": float(rets.max()),
        "normalized_return_mean": float(env.normalize(rets.mean())),
        "normalized_return_max": float(env.normalize(rets.max())),
        "ref_min": env.ref_min,
        "ref_max": env.ref_max,
        "ref_source": "D4RL d4rl/infos.py (gym v2 envs)",
        "obs_dim": int(t.observations.shape[1]),
        "act_dim": int(t.actions.shape[1]),
        "has_next_observations": t.next_observations is not None,
        "provenance": {k: v for k, v in t.attrs.items() if k not in skip},
    }
