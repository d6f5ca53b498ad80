"""Cells: one whole training configuration on one dataset, pooled over its training seeds.

Runs pool into one cell only when their resolved training configs (run.json) are equal in
everything but the seed and how the run ran (device, threads, logging intervals). A sweep
whose run is not found is keyed by what its sweep records (model, K, timestep embedding,
residual). Each cell is labelled by the settings that differ between the report's cells.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dtbench.envs import get_env
from dtbench.models.config import model_label
from dtbench.report.inputs import Inputs, Item

# how a run ran, not what it learned: never part of a cell
RUN_MECHANICS = {"seed", "device", "threads", "checkpoint_every", "log_every", "eval_every"}
RUN_MECHANICS |= {"eval_episodes", "obs_dim", "act_dim"}
# shown by name in every label
ALWAYS = ("model", "context")
_EMPTY = ("null", "{}", "[]", '""')  # on a tie, an unset value is the usual one
SHORT = {"timestep_embedding": "ts", "residual": "res", "top_percent": "top%", "d_model": "width"}
SHORT |= {"n_layer": "layers", "n_head": "heads", "head_layers": "head"}


def config_of(it: Item) -> dict:
    """The flat config that defines an item's cell (less the seed)."""
    p = it.p
    if it.run_meta is not None and "config" in it.run_meta:
        cfg = dict(it.run_meta["config"])
        flat = {**cfg.pop("model"), **cfg}
    else:
        flat = {k: p[k] for k in ("model", "context", "timestep_embedding", "residual") if k in p}
    out = {k: v for k, v in flat.items() if k not in RUN_MECHANICS and k != "keep_checkpoints"}
    if p.get("checkpoint", "final") != "final":  # not the run's final weights: say which
        out["weights"] = p["checkpoint"]
    return out


@dataclass
class Curve:
    items: list[Item]  # one per training seed, same targets
    config: dict = field(default_factory=dict)
    label: str = ""

    @property
    def p(self) -> dict:
        return self.items[0].p

    @property
    def env(self):
        return get_env(self.p["env_id"])

    @property
    def dataset(self) -> str:
        return f"{self.env.name}-{self.p['dataset_level']}"

    @property
    def model(self) -> str:
        return self.config.get("model", self.p["model"])

    @property
    def seeds(self) -> list[int]:
        return [it.p["train_seed"] for it in self.items]

    @property
    def targets(self) -> np.ndarray:
        return np.asarray(self.p["targets"], float)

    def episodes(self) -> pd.DataFrame:
        """All episodes with the training seed as `seed` (what the boundary bootstrap draws)."""
        return pd.concat(
            [it.sweep.episodes.assign(seed=it.p["train_seed"]) for it in self.items],
            ignore_index=True,
        )

    def paired_episodes(self, target: float | None = None) -> pd.DataFrame:
        """train_seed, target, reset (the episode's reset seed), value (normalized), for the
        comparisons: episodes of two cells pair by (target, reset)."""
        rows = []
        for it in self.items:
            e = it.sweep.episodes
            if target is not None:
                e = e[np.isclose(e["target"], target)]
            rows.append(
                pd.DataFrame(
                    {
                        "train_seed": it.p["train_seed"],
                        "target": e["target"].round(6),
                        "reset": e["seed"],
                        "value": self.env.normalize(e["return"].to_numpy()),
                    }
                )
            )
        return pd.concat(rows, ignore_index=True)

    def per_seed_means(self) -> np.ndarray:
        """(seeds, targets) normalized mean achieved return."""
        return np.stack([it.sweep.table["normalized_mean"].to_numpy() for it in self.items])


def _key(it: Item) -> str:
    return json.dumps([it.dataset_key, config_of(it)], sort_keys=True, default=str)


def _labels(curves: list[Curve]) -> None:
    """Label each curve by model, K and each setting in which it differs from the most
    common value among the report's curves (ties: the lowest), so labels are unique and
    the usual configuration reads plainly ("bc K=20", "bc K=20 (top%=10)"; "rvs", which
    reads no history, without K)."""
    from collections import Counter

    keys = sorted({k for c in curves for k in c.config} - set(ALWAYS))
    usual = {}
    for k in keys:
        counts = Counter(json.dumps(c.config.get(k), sort_keys=True) for c in curves)
        if len(counts) > 1:
            usual[k] = min(counts, key=lambda v: (-counts[v], v not in _EMPTY, v))
    for c in curves:
        extra = [
            f"{SHORT.get(k, k)}={_short(c.config[k])}"
            for k, ref in usual.items()
            if k in c.config
            and json.dumps(c.config[k], sort_keys=True) != ref
            and not _model_specific_default(c, k)
        ]
        base = model_label(
            c.model, c.config.get("context", c.p["context"]), c.p.get("reads_history")
        )
        c.label = base + (f" ({', '.join(extra)})" if extra else "")


def _model_specific_default(c: Curve, key: str) -> bool:
    # adaln_init only means something for ddt: leave it out of other models' labels
    return key == "adaln_init" and c.model != "ddt"


def _short(v) -> str:
    if isinstance(v, dict | list):
        return json.dumps(v, sort_keys=True)
    return f"{v:g}" if isinstance(v, float) else str(v)


def build_curves(inputs: Inputs) -> list[Curve]:
    groups: dict[str, list[Item]] = {}
    for it in inputs.items:
        groups.setdefault(_key(it), []).append(it)
    curves = []
    for items in groups.values():
        ref = items[0]
        keep = [ref]
        for it in items[1:]:
            if it.p["targets"] != ref.p["targets"] or (
                it.p["episodes_per_target"] != ref.p["episodes_per_target"]
            ):
                inputs.skipped.append((it.source, f"targets or episodes differ from {ref.source}"))
            elif it.p["train_seed"] in {k.p["train_seed"] for k in keep}:
                inputs.skipped.append(
                    (
                        it.source,
                        f"a second run with training seed {it.p['train_seed']} of the same cell",
                    )
                )
            else:
                keep.append(it)
        keep = sorted(keep, key=lambda i: i.p["train_seed"])
        curves.append(Curve(keep, config_of(ref)))
    _labels(curves)
    order = ("ddt", "dt", "bc")
    return sorted(
        curves,
        key=lambda c: (
            c.dataset,
            order.index(c.model) if c.model in order else len(order),
            -c.config.get("context", 0),
            c.label,
        ),
    )
