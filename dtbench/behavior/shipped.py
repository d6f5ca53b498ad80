"""The shipped behaviour policy sets (datasets/policies/SET/ENV/) and how they are chosen.

Two sets: `v1` (the first policies, which `seed-study-cpu` used) and `d4rl-match` (medium
within ±10% of D4RL's medium return, experts at D4RL's level; the default). Each env's
folder holds `expert.safetensors` and `medium.safetensors` (SAC actors, ~280 KB
each), `card.json` (the recipe, the training steps of each snapshot, seed, wall time, the
measured mean return and D4RL-normalized score of each, and the command that retrains them)
and `replay.hdf5`: the transitions the learner stored before the medium snapshot, in order,
as a dtbench dataset (gzip), which is what `medium-replay` is cut from. The card records
the sha256 of each of those files; a file that does not match its card is refused.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dtbench.behavior.policy import load_actor, save_actor
from dtbench.behavior.sets import DEFAULT_SET, POLICY_SETS, check_set
from dtbench.data.format import Trajectories, load, save
from dtbench.envs import EnvInfo
from dtbench.errors import UserError
from dtbench.fsutil import file_sha256, read_json, write_json
from dtbench.paths import policy_set_dir
from dtbench.provenance import simulation_versions, utc_now

RULES = {"d4rl-match": "d4rl-match", "v1": "v1"}
MEDIUM_BAND = (1 / 3, 1 / 2)  # v1: of the expert's return (docs/behavior.md)
MEDIUM_NORMALIZED = (25.0, 60.0)  # v1: and D4RL-normalized
D4RL_MEDIUM_TOLERANCE = 0.10  # d4rl-match: medium within ±10% of D4RL's medium return
# d4rl-match: the expert's floor, normalized (D4RL's expert data: hopper ~108,
# halfcheetah ~88, walker2d ~107)
EXPERT_FLOOR = {"hopper": 96.0, "halfcheetah": 80.0, "walker2d": 96.0}
REEVAL_EPISODES = 20
CANDIDATES = 5
POLICY_FILES = ("expert.safetensors", "medium.safetensors", "replay.hdf5")
# a card selected before its learner reached the expert floor (`select --medium-only`):
# medium and medium-replay ship, the expert entry is None and this records how far it is
PENDING = "expert_pending"
# NeoRL's levels: the snapshot whose deterministic return is closest to this fraction of the
# expert's deterministic return
CONSERVATIVE = {"conservative-low": 0.25, "conservative-medium": 0.50, "conservative-high": 0.75}


def env_dir(env: EnvInfo, policy_set: str) -> Path:
    return policy_set_dir(check_set(policy_set)) / env.name


def read_card(env: EnvInfo, policy_set: str = DEFAULT_SET) -> dict[str, Any]:
    """An env's card in a policy set, its files checked against the hashes it records."""
    folder = env_dir(env, policy_set)
    path = folder / "card.json"
    if not path.is_file():
        raise UserError(
            f"policy set '{policy_set}' has no {env.name} card ({path}): use another set "
            f"(--policies {', '.join(s for s in POLICY_SETS if s != policy_set)}) or train "
            f"one with `dtbench behavior train {env.name}` and `dtbench behavior select`"
        )
    card = read_json(path)
    check_files(folder, card)
    card["card_sha256"] = file_sha256(path)
    return card


def check_files(folder: Path, card: dict, names=None) -> None:
    """Every file the card lists (or `names` of them) matches the sha256 it records."""
    for name, digest in card.get("files", {}).items():
        f = folder / name
        if (names is None or name in names) and (not f.is_file() or file_sha256(f) != digest):
            raise UserError(
                f"{f} does not match the sha256 its card {folder / 'card.json'} records"
            )


def load_level_actor(env: EnvInfo, which: str, policy_set: str = DEFAULT_SET):
    card = read_card(env, policy_set)
    if card.get(which) is None:
        raise UserError(pending_message(env, card, policy_set))
    return load_actor(env_dir(env, policy_set) / f"{which}.safetensors"), card[which]


def pending_message(env: EnvInfo, card: dict, policy_set: str) -> str:
    p = card.get(PENDING, {})
    return (
        f"policy set '{policy_set}' has no {env.name} expert yet (its learner is at step "
        f"{p.get('learner_steps', 0):,}, best training evaluation "
        f"{p.get('best_normalized', 0):.1f} normalized, floor {p.get('floor', 0):g}): only "
        "medium and medium-replay collect; "
        "use --policies v1 for the others"
    )


def d4rl_medium_range(env: EnvInfo) -> tuple[float, float]:
    """d4rl-match: returns within ±10% of D4RL's medium policy's."""
    r = env.d4rl_medium_return
    return (1 - D4RL_MEDIUM_TOLERANCE) * r, (1 + D4RL_MEDIUM_TOLERANCE) * r


def medium_range(env: EnvInfo, expert_return: float) -> tuple[float, float]:
    """The raw returns a medium policy may have: [1/3, 1/2] of the expert's return, narrowed
    to [25, 60] D4RL-normalized. On halfcheetah a third of a 55-normalized expert is only
    ~20 normalized (its random reference is −280), so the normalized floor decides there;
    an empty range (an expert below 50 normalized) falls back to the fraction alone."""

    def raw(n: float) -> float:
        return env.ref_min + n / 100.0 * (env.ref_max - env.ref_min)

    lo = max(MEDIUM_BAND[0] * expert_return, raw(MEDIUM_NORMALIZED[0]))
    hi = min(MEDIUM_BAND[1] * expert_return, raw(MEDIUM_NORMALIZED[1]))
    if lo > hi:
        return MEDIUM_BAND[0] * expert_return, MEDIUM_BAND[1] * expert_return
    return lo, hi


class Measurements:
    """The returns `select` measured, kept in the learner's `measurements.json`, so that a
    selection stopped part-way (the conservative levels alone take about an hour) resumes
    where it stopped. A measurement is a fixed computation (snapshot file, episodes, reset
    and noise seed, deterministic or not); the key holds all of them, the snapshot by its
    sha256. Measured under other versions of the packages that simulate or act (gymnasium,
    mujoco, numpy, torch), the file is ignored and rewritten."""

    NAME = "measurements.json"

    def __init__(self, work: Path, env: EnvInfo):
        self.path, self.env = Path(work) / self.NAME, env
        self.versions = simulation_versions()
        old = read_json(self.path) if self.path.is_file() else {}
        same = old.get("env_id") == env.env_id and old.get("versions") == self.versions
        self.entries: dict[str, list[float]] = dict(old.get("entries", {})) if same else {}
        self.earlier = set(self.entries)  # recorded by an earlier run

    @staticmethod
    def key(snapshot: Path, step: int, episodes: int, seed: int, det: bool) -> str:
        return f"{step}|{file_sha256(snapshot)}|{episodes}|{seed}|{'det' if det else 'sampled'}"

    def get(self, snapshot: Path, step: int, episodes: int, seed: int, det: bool, run):
        """The measurement's (mean, std) and where it came from: 'earlier' (an earlier run's
        record), 'now' (this run measured it already) or 'new' (`run()`, then recorded)."""
        key = self.key(snapshot, step, episodes, seed, det)
        seen = "earlier" if key in self.earlier else "now" if key in self.entries else "new"
        if seen == "new":
            self.entries[key] = list(run())
            write_json(
                self.path,
                {"env_id": self.env.env_id, "versions": self.versions, "entries": self.entries},
            )
        mean, std = self.entries[key]
        return (mean, std), seen


def select_policies(
    env: EnvInfo,
    work: Path,
    out: Path | None = None,
    episodes: int = REEVAL_EPISODES,
    rule: str = "v1",
    conservative: bool = False,
    medium_only: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Choose expert and medium from a learner's snapshots and write them with their card.

    expert: of the CANDIDATES snapshots with the best training-time evaluation, the one with
    the best mean return over `episodes` fresh stochastic episodes; under the `d4rl-match`
    rule it must reach EXPERT_FLOOR.
    medium (`v1`): the earliest snapshot whose mean return over `episodes` episodes lies
    within [1/3, 1/2] of the expert's and within [25, 60] D4RL-normalized; if none does, the
    snapshot closest to the middle of that range. (`d4rl-match`): of the snapshots before the
    expert's within ±10% of D4RL's medium return, the steadiest (lowest return std over the
    fresh episodes: a medium policy, not a mix of falls and expert runs); none is an error.

    Only snapshots present are considered (a packed learner keeps some: portable.py).
    `medium_only` (d4rl-match): the medium and its replay now, the expert when the learner
    reaches the floor; a later full selection into the same folder keeps that medium, and so
    does a d4rl-match selection again into a complete card from the same learner.
    `progress` is told, after each snapshot measured, what has been measured so far (the
    conservative levels alone can measure hundreds: about an hour of one core).
    """
    if rule not in RULES:
        raise UserError(f"unknown selection rule '{rule}': {', '.join(RULES)}")
    from dtbench.behavior.recipe import evaluate_actor

    work = Path(work)
    evals_path = work / "evals.csv"
    if not evals_path.is_file():
        raise UserError(f"{work} holds no learner evaluations (evals.csv)")
    if medium_only and rule != "d4rl-match":
        raise UserError(
            "--medium-only selects under the d4rl-match rule (v1's medium needs the expert)"
        )
    with open(evals_path) as f:
        evals = [(int(r["step"]), float(r["return_mean"])) for r in csv.DictReader(f)]
    state = read_json(work / "state.json")

    def snap(step: int) -> Path:
        return work / "snapshots" / f"{step:08d}.safetensors"

    count = [0, 0]  # measured now, read from an earlier run's measurements.json
    done = Measurements(work, env)

    def tell(what: str, step: int, cached: bool) -> None:
        count[cached] += 1
        if progress is not None:
            earlier = f", {count[1]} from an earlier run" if count[1] else ""
            progress(f"{count[0]} snapshots measured{earlier} ({what}: step {step})")

    def measure(step: int, what: str, deterministic: bool = False) -> tuple[float, float]:
        seed = (30_000 if deterministic else 20_000) + step

        def run():
            return evaluate_actor(
                load_actor(snap(step)), env, episodes, seed=seed, deterministic=deterministic
            )

        m, seen = done.get(snap(step), step, episodes, seed, deterministic, run)
        if seen != "now":  # a measurement this run already made is not told again
            tell(what, step, seen == "earlier")
        return m

    evals = [e for e in evals if snap(e[0]).is_file()]
    if not evals:
        raise UserError(f"{work} holds no snapshots to select from")
    out = Path(out) if out else env_dir(env, rule)
    kept = None if medium_only else _kept_card(out, env, state, rule)
    top = sorted(evals, key=lambda e: -e[1])[:CANDIDATES]
    measured = {step: measure(step, "expert") for step, _ in top} if not medium_only else {}
    if medium_only:
        expert_step, expert_ret = max(st for st, _ in evals) + 1, float("nan")
    else:
        expert_step = max(measured, key=lambda s: measured[s][0])
        expert_ret = measured[expert_step][0]
    if (
        not medium_only
        and rule == "d4rl-match"
        and env.normalize(expert_ret) < EXPERT_FLOOR[env.name]
    ):
        raise UserError(
            f"{work}: the best expert candidate (step {expert_step}) scores "
            f"{env.normalize(expert_ret):.1f} normalized over {episodes} episodes, below the "
            f"d4rl-match floor {EXPERT_FLOOR[env.name]:g}: train longer (or select "
            "--medium-only now)"
        )
    lo, hi = medium_range(env, expert_ret) if rule == "v1" else d4rl_medium_range(env)
    medium_step = None
    closest = None
    if kept is not None:
        if kept["medium"]["step"] >= expert_step:
            raise UserError(
                f"{out}: its medium (step {kept['medium']['step']}) is not before the expert "
                f"found (step {expert_step})"
            )
        evals_for_medium = []  # the medium is the kept card's
    else:
        evals_for_medium = sorted(evals)
    for step, ret in evals_for_medium:
        if step >= expert_step:
            break
        if not (0.6 * lo <= ret <= 1.4 * hi):
            continue  # far outside the band on the training evaluation: not worth measuring
        m = measured.get(step) or measure(step, "medium")
        measured[step] = m
        if lo <= m[0] <= hi:
            # v1: the earliest in the band; d4rl-match: the steadiest (lowest std) of them
            if medium_step is None or m[1] < measured[medium_step][1]:
                medium_step = step
            if rule == "v1":
                break
            continue
        gap = abs(m[0] - (lo + hi) / 2)
        if closest is None or gap < closest[0]:
            closest = (gap, step)
    if kept is None and medium_step is None and (rule == "d4rl-match" or closest is None):
        near = "" if closest is None else f" (closest: step {closest[1]})"
        raise UserError(
            f"no snapshot before step {expert_step} has a medium return in "
            f"{lo:.0f}–{hi:.0f} over {episodes} fresh episodes{near}"
        )
    if kept is None and medium_step is None:
        medium_step = closest[1]
    out.mkdir(parents=True, exist_ok=True)
    card: dict[str, Any] = {
        "env_id": env.env_id,
        "learner": state.get(
            "learner", "stable-baselines3 SAC (MlpPolicy, 2×256 ReLU, tanh-Gaussian, auto entropy)"
        ),
        "learner_group": state.get("group", [env.name]),
        "learner_bf16": state.get("bf16", False),
        "learner_segments": state.get("segments", []),
        "recipe": state["recipe"],
        "seed": state["recipe"]["seed"],
        "learner_steps_total": state["steps_done"],
        "learner_wall_s": state["wall_s"],
        "policy_set": rule,
        "selection": _selection_text(rule, env, episodes, lo, hi),
        "retrain": _retrain_command(env, state, rule),
        **({"retrain_note": note} if (note := _retrain_caveat(state)) else {}),
        "training_evaluations": [{"step": step, "return_mean": ret} for step, ret in sorted(evals)],
        "selected_at": utc_now(),
    }
    if medium_only:
        best = max(evals, key=lambda e: e[1])
        card["expert"] = None
        card[PENDING] = {
            "floor": EXPERT_FLOOR[env.name],
            "learner_steps": state["steps_done"],
            "best_training_eval_step": best[0],
            "best_normalized": float(env.normalize(best[1])),
        }
    else:
        card["expert"] = _ship(
            env,
            snap(expert_step),
            out / "expert.safetensors",
            expert_step,
            measured[expert_step],
            episodes,
            expert_ret,
        )
    if kept is not None:  # the kept card's medium and replay stand; its fraction updates
        medium_step = kept["medium"]["step"]
        card["medium"] = {
            **kept["medium"],
            "fraction_of_expert": kept["medium"]["return_mean"] / expert_ret,
        }
        card["medium_selected_at"] = kept.get("medium_selected_at") or kept.get("selected_at")
    else:
        card["medium"] = _ship(
            env,
            snap(medium_step),
            out / "medium.safetensors",
            medium_step,
            measured[medium_step],
            episodes,
            expert_ret,
        )
        _ship_replay(work, medium_step, card, out, env)
        if medium_only:
            card["medium"]["fraction_of_expert"] = None
            card["retrain"] += " --medium-only"
    card["replay"] = {"file": "replay.hdf5", "transitions": medium_step}
    if conservative and not medium_only:
        card.update(_conservative(env, evals, expert_step, snap, episodes, out, measure))
    files = [*POLICY_FILES, *(f"{lv}.safetensors" for lv in CONSERVATIVE if lv in card)]
    if medium_only:
        files.remove("expert.safetensors")
    card["files"] = {name: file_sha256(out / name) for name in files}
    write_json(out / "card.json", card)
    return card


def _kept_card(out: Path, env: EnvInfo, state: dict, rule: str) -> dict | None:
    """The card in `out` whose medium and replay a d4rl-match selection keeps: a medium-only
    card from this learner, or a complete one from it (selecting again, e.g. after longer
    training, must not change the shipped medium and medium-replay data; a packed learner
    may not even hold the medium's snapshot any more). None: the medium is selected."""
    path = out / "card.json"
    if rule != "d4rl-match" or not path.is_file():
        return None
    card = read_json(path)
    ours = card["env_id"] == env.env_id and card["seed"] == state["recipe"]["seed"]
    if card.get("expert") is None and PENDING in card:
        if not ours:
            raise UserError(f"{path} is a medium-only card from another learner")
    elif not ours or card.get("policy_set") != rule:
        return None  # another learner's selection: replaced
    check_files(out, card, ("medium.safetensors", "replay.hdf5"))
    return card


def _ship_replay(work: Path, medium_step: int, card: dict, out: Path, env: EnvInfo) -> None:
    replay = replay_transitions(work, medium_step)
    if not (replay["terminals"][-1] or replay["timeouts"][-1]):
        replay["timeouts"][-1] = True  # the episode running at the medium step is cut there
    t = Trajectories(**replay, env_id=env.env_id, level="medium-replay")
    t.attrs = {
        "behavior_policy": f"sac learner's replay buffer up to the medium snapshot "
        f"(step {medium_step})",
        "learner": card["learner"],
        "seed": card["seed"],
    }
    # next_observations are the next rows' observations but at episode ends: keep those only
    save(t, out / "replay.hdf5", compress=True, compact=True)


def _ship(
    env, snapshot: Path, dest: Path, step: int, measured, episodes: int, ref: float, **extra
) -> dict[str, Any]:
    """Copy a snapshot's actor to `dest`; its card entry: step, return over the fresh
    episodes, normalized score and fraction of the reference (the expert's) return."""
    mean, std = measured
    save_actor(load_actor(snapshot), dest)
    return {
        "step": step,
        "return_mean": mean,
        "return_std": std,
        "episodes": episodes,
        **({"deterministic": extra.pop("deterministic")} if "deterministic" in extra else {}),
        "normalized": float(env.normalize(mean)),
        "fraction_of_expert": float(mean / ref),
        **extra,
    }


def _conservative(env, evals, expert_step, snap, episodes, out, measure) -> dict[str, Any]:
    """NeoRL-style levels: for each fraction f of the expert's deterministic return, the
    snapshot (up to the expert's) whose deterministic return over `episodes` fresh episodes
    is closest to f × it. Candidates are preselected by their training evaluation."""

    def det(step: int, what: str) -> tuple[float, float]:
        return measure(step, what, deterministic=True)

    best, _ = det(expert_step, "expert, deterministic")
    cache: dict[int, tuple[float, float]] = {}
    picked: dict[str, Any] = {}
    for level, f in CONSERVATIVE.items():
        want = f * best
        steps = [s for s, r in evals if s <= expert_step and 0.4 * want <= r <= 1.8 * want]
        if not steps:
            raise UserError(f"no snapshot near {f:.0%} of the expert's return ({want:.0f})")
        for i, s in enumerate(steps, 1):
            if s not in cache:
                cache[s] = det(s, f"{level}, candidate {i} of {len(steps)}")
        step = min(steps, key=lambda s: abs(cache[s][0] - want))
        picked[level] = _ship(
            env,
            snap(step),
            out / f"{level}.safetensors",
            step,
            cache[step],
            episodes,
            best,
            deterministic=True,
            target_fraction=f,
        )
    picked["expert_deterministic_return"] = best
    return picked


def _selection_text(rule: str, env: EnvInfo, episodes: int, lo: float, hi: float) -> str:
    expert = f"expert: best of the {CANDIDATES} best-evaluated snapshots over {episodes} "
    expert += "fresh stochastic episodes"
    if rule == "v1":
        return (
            f"{expert}; medium: earliest snapshot within [1/3, 1/2] of the expert's return "
            f"and [25, 60] normalized ({lo:.0f}–{hi:.0f} here; else the closest to the middle)"
        )
    return (
        f"{expert}, at least {EXPERT_FLOOR[env.name]:g} normalized; medium: of the snapshots "
        f"within ±10% of D4RL's medium return {env.d4rl_medium_return:,.0f} ({lo:.0f}–{hi:.0f}), "
        "the one with the lowest return std"
    )


def _retrain_command(env: EnvInfo, state: dict, rule: str = "v1") -> str:
    """The commands that train this learner again: one `behavior train` for each stretch of
    segments with the same group and precision (a member goes on alone from a group's
    checkpoint), then the selection."""
    seed = state["recipe"]["seed"]
    every = state["recipe"].get("eval_every", 10_000)
    flags = f" --eval-every {every}" if every != 10_000 else ""
    if state.get("group") is None:  # an SB3 learner
        runs = [(f"{env.name} --learner sb3 --seed {seed}", state["steps_done"])]
    else:
        segments = state.get("segments") or [{"from_step": 0}]
        runs = []
        for seg in segments:
            group = " ".join(seg.get("group", state["group"]))
            precision = "bf16" if seg.get("bf16", state.get("bf16")) else "fp32"
            how = f"{group} --seed {seed} --precision {precision}"
            if runs and runs[-1][0] == how:
                continue
            if runs:
                runs[-1] = (runs[-1][0], seg["from_step"])
            runs.append((how, None))
        runs[-1] = (runs[-1][0], state["steps_done"])
    cmd = " && ".join(f"dtbench behavior train {how}{flags} --steps {n}" for how, n in runs)
    cmd += f" && dtbench behavior select {env.name} --rule {rule}"
    return cmd


def _retrain_caveat(state: dict) -> str | None:
    """Why `_retrain_command` gives a learner of the same recipe but not this one, if it
    does: segments recorded before the learner drew its batches from the last `buffer_size`
    transitions (no `replay_window`) that ran past that many steps drew from all of them."""
    window = state["recipe"].get("buffer_size")
    segments = state.get("segments", [])
    bounds = [int(s["from_step"]) for s in segments] + [int(state["steps_done"])]
    old = [
        (a, b)
        for seg, a, b in zip(segments, bounds, bounds[1:], strict=False)
        if "replay_window" not in seg and window and b > window
    ]
    if not old:
        return None
    a, b = max(old[0][0], window), old[-1][1]
    return (
        f"steps {a:,}–{b:,} drew their batches from every stored transition, not the last "
        f"{window:,} (dtbench before its replay-window fix): the retrain commands train a "
        "learner of the same recipe, not this one"
    )


def shipped_replay(env: EnvInfo, policy_set: str = DEFAULT_SET) -> Trajectories | None:
    """The shipped replay prefix of env's learner, if the set's folder has one."""
    path = env_dir(env, policy_set) / "replay.hdf5"
    return load(path) if path.is_file() else None


def replay_transitions(work: Path, until_step: int) -> dict[str, np.ndarray]:
    """The first `until_step` transitions of the learner's replay buffer, in the order seen
    (dtbench's learner: replay.npz; an SB3 learner: replay.pkl)."""
    if (Path(work) / "replay.npz").is_file():
        from dtbench.behavior.train import read_replay

        return read_replay(work, until_step)
    from stable_baselines3.common.save_util import load_from_pkl

    path = Path(work) / "replay.pkl"
    if not path.is_file():
        raise UserError(f"medium-replay needs the learner's replay buffer {path}")
    buf = load_from_pkl(path)
    filled = buf.buffer_size if buf.full else buf.pos
    if buf.full or filled < until_step:
        raise UserError(
            f"{path} holds {filled} transitions in order, fewer than the "
            f"{until_step} seen before the medium snapshot"
        )
    sl = slice(0, until_step)
    dones = buf.dones[sl, 0].astype(bool)
    timeouts = buf.timeouts[sl, 0].astype(bool) & dones
    return {
        "observations": buf.observations[sl, 0].astype(np.float32),
        "actions": buf.actions[sl, 0].astype(np.float32),
        "rewards": buf.rewards[sl, 0].astype(np.float32),
        "terminals": dones & ~timeouts,
        "timeouts": timeouts,
        "next_observations": buf.next_observations[sl, 0].astype(np.float32),
    }
