"""Read D4RL-layout HDF5 files and Minari datasets; write Minari datasets."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dtbench.data.format import Trajectories, open_hdf5, validate
from dtbench.envs import ENVS, EnvInfo, get_env
from dtbench.errors import UserError
from dtbench.fsutil import atomic_path, read_json
from dtbench.provenance import command_line, package_versions, utc_now

_LEVEL_RE = re.compile(r"(medium[-_]replay|medium[-_]expert|medium|expert|random)")


def guess_env(text: str, obs_dim: int | None, act_dim: int | None, source: str) -> EnvInfo:
    """The env named in `text` (a file name or id), else the only env with these dims."""
    low = text.lower()
    for info in ENVS.values():
        if info.name in low or info.env_id.lower() in low:
            return info
    fits = [e for e in ENVS.values() if (e.obs_dim, e.act_dim) == (obs_dim, act_dim)]
    if len(fits) == 1:
        return fits[0]
    if fits:
        names = " and ".join(e.name for e in fits)
        raise UserError(
            f"cannot tell the env of {source} (obs dim {obs_dim} fits {names}): pass --env"
        )
    raise UserError(
        f"cannot tell the env of {source}: obs dim {obs_dim} / action dim {act_dim} fits no "
        "known env"
    )


def guess_level(text: str) -> str:
    m = _LEVEL_RE.search(text.lower())
    return m.group(1).replace("_", "-") if m else "unknown"


def _float32(arr: np.ndarray, key: str, source: str) -> np.ndarray:
    if arr.dtype.kind not in "fiu":
        raise UserError(f"{source}: '{key}' has dtype {arr.dtype}, expected a number")
    return arr.astype(np.float32)


def _close_last_episode(terminals: np.ndarray, timeouts: np.ndarray) -> bool:
    """D4RL files often end mid-episode: mark that last step a truncation. True if marked."""
    timeouts &= ~terminals  # a step that is both is a terminal
    if not (terminals[-1] or timeouts[-1]):
        timeouts[-1] = True
        return True
    return False


def _import_attrs(source: str, kind: str, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "imported_from": source,
        "imported_format": kind,
        "imported_at": utc_now(),
        "command_line": command_line(),
        "dtbench_version": package_versions()["dtbench"],
        "package_versions": package_versions(),
        **extra,
    }


def read_d4rl(path: Path, env: str | None = None, level: str | None = None) -> Trajectories:
    """A D4RL-layout file: flat observations/actions/rewards/terminals/timeouts arrays."""
    with open_hdf5(path) as f:
        for key in ("observations", "actions", "rewards", "terminals"):
            if key not in f or not isinstance(f[key], h5py.Dataset):
                raise UserError(f"{path} lacks the '{key}' array of the D4RL layout")
        obs = _float32(f["observations"][()], "observations", str(path))
        act = _float32(f["actions"][()], "actions", str(path))
        rew = _float32(f["rewards"][()], "rewards", str(path))
        if rew.ndim == 2 and rew.shape[1] == 1:
            rew = rew[:, 0]
        terminals = f["terminals"][()].astype(bool).reshape(-1)
        timeouts = (
            f["timeouts"][()].astype(bool).reshape(-1)
            if "timeouts" in f
            else np.zeros_like(terminals)
        )
        nxt = (
            _float32(f["next_observations"][()], "next_observations", str(path))
            if "next_observations" in f
            else None
        )
        meta = {}
        if "metadata" in f and isinstance(f["metadata"], h5py.Group):
            f["metadata"].visititems(
                lambda k, v: (
                    meta.__setitem__(k, _scalar(v[()]))
                    if isinstance(v, h5py.Dataset) and v.size == 1
                    else None
                )
            )
    if obs.ndim != 2 or act.ndim != 2:
        raise UserError(f"{path}: observations and actions must be 2-D arrays")
    n = len(rew)
    for key, arr in (
        ("observations", obs),
        ("actions", act),
        ("terminals", terminals),
        ("timeouts", timeouts),
    ):
        if len(arr) != n:
            raise UserError(
                f"{path}: arrays have unequal lengths ('{key}' has {len(arr)}, 'rewards' has {n})"
            )
    if n == 0:
        raise UserError(f"{path} holds no transitions")
    info = get_env(env) if env else guess_env(path.name, obs.shape[1], act.shape[1], str(path))
    cut = _close_last_episode(terminals, timeouts)
    t = Trajectories(
        obs,
        act,
        rew,
        terminals,
        timeouts,
        env_id=info.env_id,
        level=level or guess_level(path.name),
        next_observations=nxt,
        attrs=_import_attrs(
            str(path),
            "d4rl",
            {"imported_last_episode_cut": cut, "source_metadata": meta or None},
        ),
    )
    validate(t, str(path))
    return t


def _scalar(v: Any) -> Any:
    v = v.item() if isinstance(v, np.ndarray | np.generic) else v
    return v.decode() if isinstance(v, bytes) else v


def minari_data_dir(source: str) -> Path | None:
    """The `data/` folder of a Minari dataset given as a directory or an id, if one exists."""
    p = Path(source)
    for cand in (p / "data", p):
        if (cand / "metadata.json").is_file():
            return cand
    if not p.exists():
        from minari.storage.datasets_root_dir import get_dataset_path

        root = Path(get_dataset_path(source))
        if (root / "data" / "metadata.json").is_file():
            return root / "data"
    return None


def read_minari(data_dir: Path, env: str | None = None, level: str | None = None) -> Trajectories:
    """A Minari dataset, read through minari's own loader."""
    import minari

    try:
        ds = minari.MinariDataset(data_dir)
    except (ValueError, OSError, KeyError, AssertionError) as e:
        raise UserError(f"{data_dir} cannot be read as a Minari dataset: {e}") from None
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("obs", "next", "act", "rew", "term", "trunc")
    }
    for ep in ds.iterate_episodes():
        o = np.asarray(ep.observations)
        if not isinstance(ep.observations, np.ndarray) or o.ndim != 2:
            raise UserError(f"{data_dir}: only flat Box observations can be imported")
        parts["obs"].append(o[:-1])
        parts["next"].append(o[1:])
        parts["act"].append(np.asarray(ep.actions))
        parts["rew"].append(np.asarray(ep.rewards).reshape(-1))
        term = np.asarray(ep.terminations, bool).reshape(-1).copy()
        trunc = np.asarray(ep.truncations, bool).reshape(-1).copy()
        # every Minari episode is whole: whatever its flags say, it ends at its last step
        _close_last_episode(term, trunc)
        term[:-1] = trunc[:-1] = False
        parts["term"].append(term)
        parts["trunc"].append(trunc)
    if not parts["rew"]:
        raise UserError(f"{data_dir} holds no episodes")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    spec = ds.spec
    env_text = f"{ds.id} {getattr(ds.env_spec, 'id', '')}"
    obs_dim, act_dim = cat["obs"].shape[1], cat["act"].shape[1]
    info = get_env(env) if env else guess_env(env_text, obs_dim, act_dim, str(data_dir))
    meta = read_json(data_dir / "metadata.json")
    t = Trajectories(
        _float32(cat["obs"], "observations", str(data_dir)),
        _float32(cat["act"], "actions", str(data_dir)),
        _float32(cat["rew"], "rewards", str(data_dir)),
        cat["term"],
        cat["trunc"],
        env_id=info.env_id,
        level=level or guess_level(ds.id),
        next_observations=_float32(cat["next"], "next_observations", str(data_dir)),
        attrs=_import_attrs(
            str(data_dir),
            "minari",
            {
                "minari_dataset_id": spec.dataset_id,
                "minari_version": meta.get("minari_version"),
                "source_ref_min_score": meta.get("ref_min_score"),
                "source_ref_max_score": meta.get("ref_max_score"),
                "behavior_policy": meta.get("algorithm_name"),
            },
        ),
    )
    validate(t, str(data_dir))
    return t


def import_any(source: str, env: str | None = None, level: str | None = None) -> Trajectories:
    """Dispatch on what `source` is: a Minari directory or id, else a D4RL-layout HDF5 file."""
    data_dir = minari_data_dir(source)
    if data_dir is not None:
        return read_minari(data_dir, env, level)
    p = Path(source)
    if not p.exists():
        raise UserError(
            f"{source} is neither a file, a directory, nor a Minari dataset id under "
            f"{os.environ.get('MINARI_DATASETS_PATH', '~/.minari/datasets')}"
        )
    if p.is_dir():
        raise UserError(f"{source} is a directory without a Minari metadata.json")
    return read_d4rl(p, env, level)


def default_minari_id(t: Trajectories) -> str:
    return f"dtbench/{t.env.name}/{t.level}-v0"


def export_minari(t: Trajectories, out: Path, dataset_id: str) -> Path:
    """Write `t` as a Minari dataset at `out` (its `data/` folder holds metadata.json and
    main_data.hdf5), through minari's own writer. Written to a temporary folder first."""
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    # minari resolves its root itself: a relative path would be joined onto it twice
    out = Path(out).absolute()
    if t.next_observations is None:
        raise UserError(
            "this dataset has no next_observations, so the final observation of each episode "
            "is unknown and Minari's (T+1)-observation episodes cannot be written"
        )
    buffers = []
    for i, (s, n) in enumerate(zip(t.episode_starts, t.episode_lengths, strict=True)):
        sl = slice(int(s), int(s + n))
        obs = np.concatenate([t.observations[sl], t.next_observations[sl][-1:]])
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=t.actions[sl],
                rewards=t.rewards[sl],
                terminations=t.terminals[sl],
                truncations=t.timeouts[sl],
                infos={},
            )
        )
    with atomic_path(out) as tmp:
        scratch = Path(tempfile.mkdtemp(prefix="dtbench-minari-", dir=out.parent))
        old_root = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = str(scratch)
        try:
            with warnings.catch_warnings():
                # minari nags about the author and permalink fields a dtbench export leaves empty
                warnings.simplefilter("ignore", UserWarning)
                minari.create_dataset_from_buffers(
                    dataset_id=dataset_id,
                    buffer=buffers,
                    env=t.env.env_id,
                    algorithm_name=str(t.attrs.get("behavior_policy", "unknown")),
                    ref_min_score=t.env.ref_min,
                    ref_max_score=t.env.ref_max,
                    description=f"dtbench {t.env.name} {t.level} dataset, exported by dtbench",
                    data_format="hdf5",
                )
            shutil.move(str(scratch / dataset_id), str(tmp))
        finally:
            if old_root is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old_root
            shutil.rmtree(scratch, ignore_errors=True)
    return out
