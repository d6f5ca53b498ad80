"""A learner's state small enough to commit: its replay buffer as the actions alone.

An expert takes ~1M SAC steps, more than one working session of one core, and a learner's
directory holds ~170 bytes a transition of replay (observations twice, actions, rewards,
flags) plus a 280 KB snapshot per evaluation. MuJoCo is deterministic: the stored
transitions follow from the env, the reset seed of each training segment (the learner
resets with `seed + from_step` when it starts or resumes, unseeded after that) and the
actions taken. So `pack` keeps checkpoint.pt, state.json, evals.csv, the snapshots of the
best evaluations and of every 25,000th step, and `actions.npz` (24 bytes a transition on
halfcheetah and walker2d) with the sha256 of every replay array; `unpack` steps the env
through the actions again, checks each rebuilt array against its hash (a different MuJoCo
or Gymnasium build that steps differently is refused) and writes replay.npz: `dtbench
behavior train` resumes from it as from the original directory (tested).
"""

from __future__ import annotations

import csv
import hashlib
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from dtbench.behavior.recipe import trim_evals
from dtbench.data.format import TRANSITION_KEYS
from dtbench.envs import EnvInfo, get_env, make_env
from dtbench.errors import UserError
from dtbench.fsutil import atomic_path, read_json, save_npz, write_json
from dtbench.provenance import simulation_versions

PACKED = "packed.json"
KEEP = ("checkpoint.pt", "state.json", "evals.csv")


def array_sha256(x: np.ndarray) -> str:
    h = hashlib.sha256(f"{x.dtype.str}{x.shape}".encode())
    h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def _kept_snapshots(work: Path, n: int, every: int, until: int) -> list[str]:
    """The snapshot files up to the checkpoint of the n best training evaluations (what
    `select` measures as expert candidates), of every `every`-th step (what the
    conservative levels are picked from, at that resolution) and the latest."""
    with open(work / "evals.csv") as f:
        evals = [(int(r["step"]), float(r["return_mean"])) for r in csv.DictReader(f)]
    evals = [e for e in evals if e[0] <= until]  # later ones are redone on resume
    steps = {s for s, _ in sorted(evals, key=lambda e: -e[1])[:n]}
    steps |= {s for s, _ in evals if s % every == 0}
    steps |= {max(s for s, _ in evals)} if evals else set()
    names = [f"{s:08d}.safetensors" for s in sorted(steps)]
    return [m for m in names if (work / "snapshots" / m).is_file()]


def pack(work: Path, out: Path, snapshots: int = 5, every: int = 25_000) -> dict[str, Any]:
    """Write the portable state of the learner in `work` to `out` (replaced atomically)."""
    work, out = Path(work), Path(out)
    for name in (*KEEP, "replay.npz"):
        if not (work / name).is_file():
            raise UserError(f"{work} has no {name}: not a dtbench learner at a checkpoint")
    state = read_json(work / "state.json")
    with np.load(work / "replay.npz") as z:
        arrays = {k: z[k] for k in TRANSITION_KEYS}
    n = len(arrays["rewards"])
    if n != int(state["steps_done"]):
        raise UserError(
            f"{work}: replay.npz holds {n} transitions, state.json {state['steps_done']}"
        )
    meta = {
        "env_id": state["env_id"],
        "steps_done": n,
        "segments": [int(s["from_step"]) for s in state["segments"]],
        "seed": int(state["recipe"]["seed"]),
        "sha256": {k: array_sha256(v) for k, v in arrays.items()},
        "snapshots": _kept_snapshots(work, snapshots, every, n),
    }
    with atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        for name in KEEP:
            shutil.copy2(work / name, tmp / name)
        trim_evals(tmp, n)  # evaluations after the checkpoint are redone on resume
        (tmp / "snapshots").mkdir()
        for name in meta["snapshots"]:
            shutil.copy2(work / "snapshots" / name, tmp / "snapshots" / name)
        save_npz(tmp / "actions.npz", actions=arrays["actions"])
        write_json(tmp / PACKED, meta)
    return meta


def resimulate(env: EnvInfo, actions: np.ndarray, segments: list[int], seed: int) -> dict:
    """The transitions a learner stored, rebuilt from its actions: each segment starts
    with a reset seeded `seed + from_step`, later resets are unseeded, and the transition
    before a resume (the episode then running is not continued) is marked a timeout, as
    the learner marks it when it loads its replay."""
    n = len(actions)
    o = env.obs_dim
    out = {
        "observations": np.zeros((n, o), np.float32),
        "actions": actions,
        "rewards": np.zeros(n, np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
        "next_observations": np.zeros((n, o), np.float32),
    }
    bounds = [*segments, n]
    g = make_env(env)
    try:
        for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
            if start and not out["terminals"][start - 1]:
                out["timeouts"][start - 1] = True
            obs = g.reset(seed=seed + start)[0].astype(np.float32)
            for i in range(start, stop):
                o2, r, term, trunc, _ = g.step(actions[i])
                out["observations"][i] = obs
                out["rewards"][i] = r
                out["terminals"][i] = term
                out["timeouts"][i] = trunc and not term
                out["next_observations"][i] = o2
                obs = out["next_observations"][i].copy()
                if term or trunc:
                    obs = g.reset()[0].astype(np.float32)
    finally:
        g.close()
    return out


def _versions_hint(packed: Path) -> str:
    """Which simulation packages differ from those the learner last trained under."""
    state = read_json(packed / "state.json")
    segments = state.get("segments") or [{}]
    then = segments[-1].get("versions") or state.get("package_versions", {})
    now = simulation_versions()
    diff = [k for k in now if k in then and then[k] != now[k]]
    if not diff:
        return "another MuJoCo or Gymnasium build?"
    was, this = (", ".join(f"{k} {v[k]}" for k in diff) for v in (then, now))
    return f"it trained under {was}; this is {this}"


def unpack(packed: Path, work: Path) -> dict[str, Any]:
    """Rebuild a learner directory from its packed state; refuse a rebuild that differs."""
    packed, work = Path(packed), Path(work)
    if not (packed / PACKED).is_file():
        raise UserError(f"{packed} is not a packed learner (no {PACKED})")
    if (work / "state.json").exists():
        raise UserError(f"{work} already holds a learner: remove it or unpack elsewhere")
    meta = read_json(packed / PACKED)
    env = get_env(meta["env_id"])
    with np.load(packed / "actions.npz") as z:
        actions = z["actions"]
    if len(actions) != meta["steps_done"]:
        raise UserError(f"{packed}: actions.npz does not hold {meta['steps_done']} steps")
    arrays = resimulate(env, actions, meta["segments"], meta["seed"])
    bad = [k for k, v in arrays.items() if array_sha256(v) != meta["sha256"][k]]
    if bad:
        raise UserError(
            f"{packed}: re-simulating the actions gives other {', '.join(bad)} than the "
            f"learner stored ({_versions_hint(packed)}): cannot resume exactly"
        )
    with atomic_path(work) as tmp:
        tmp.mkdir(parents=True)
        for name in KEEP:
            shutil.copy2(packed / name, tmp / name)
        shutil.copytree(packed / "snapshots", tmp / "snapshots")
        save_npz(tmp / "replay.npz", **arrays)
    return meta
