"""Study files: a TOML grid of envs × levels × models × contexts × variants × seeds.

    name = "smoke"
    [grid]
    envs = ["hopper"]            levels = ["random"]
    models = ["dt", "ddt"]       contexts = [20]        seeds = [0, 1]
    variants = [{}, {residual = "gated"}]     # config overrides per variant (optional)
    models = [..., {model = "rvs", seeds = [0, 1]}]  # one configuration, at its own seeds
    [data]   transitions = 3000, seed = 0     # per dataset (optional: the level's default)
             policies = "d4rl-match"          # the behaviour policy set (or "v1")
    [train]  preset = "smoke", steps = 30, set = {lr = 1e-3}   (steps, set optional)
    [sweep]  targets = "0:120:6", episodes = 2, max_steps = 50 (targets, max_steps optional)
    [report] bootstrap = 100
    [resources] threads_per_cell = 1          # torch threads (and Ray CPUs) per cell

docs/studies.md describes every key.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtbench.behavior.sets import DEFAULT_SET, check_set
from dtbench.envs import check_level, get_env
from dtbench.errors import UserError
from dtbench.evaluate.targets import check_spec
from dtbench.models.config import MODEL_NAMES, known_model
from dtbench.paths import studies_root
from dtbench.train.config import PRESETS, parse_overrides, resolve_config

_KNOWN = {
    "": {"name", "description", "grid", "data", "train", "sweep", "report", "resources"},
    "grid": {"envs", "levels", "models", "contexts", "seeds", "variants"},
    "data": {"transitions", "seed", "policies"},
    "train": {"preset", "steps", "set"},
    "sweep": {"targets", "episodes", "max_steps"},
    "report": {"bootstrap"},
    "resources": {"threads_per_cell"},
}


@dataclass(frozen=True)
class Cell:
    """One trained and swept model of the grid."""

    env: str
    level: str
    model: str
    context: int | None  # None: the preset's
    variant: tuple[tuple[str, Any], ...]  # sorted overrides of this variant
    seed: int

    @property
    def dataset(self) -> str:
        return f"{self.env}-{self.level}"

    @property
    def name(self) -> str:
        k = f"_K{self.context}" if self.context is not None else ""
        v = "".join(f"_{key}-{val}" for key, val in self.variant)
        return f"{self.dataset}__{self.model}{k}{v}__seed{self.seed}"


def name_parts(name: str) -> tuple[str, str]:
    """(env, configuration) of a cell named by `Cell.name`: the configuration is the name
    less its dataset and seed, what the cells of one model and variant share across datasets
    and seeds. A name of another form is its own configuration."""
    env = name.split("-")[0]  # a study names envs by their short names (load_study), none with "-"
    return env, (name.split("__")[1] if name.count("__") == 2 else name)


@dataclass
class Study:
    name: str
    description: str
    cells: list[Cell]
    datasets: list[tuple[str, str]]  # (env, level)
    transitions: int | None
    data_seed: int
    policies: str
    preset: str
    steps: int | None
    overrides: dict[str, Any]
    targets: str | None
    episodes: int
    max_steps: int | None
    bootstrap: int
    threads_per_cell: int
    source: str
    raw: dict[str, Any] = field(repr=False, default_factory=dict)


def shipped_studies() -> dict[str, Path]:
    root = studies_root()
    return {p.stem: p for p in root.iterdir() if p.suffix == ".toml"}


def cell_config(study: Study, cell: Cell):
    """A cell's TrainConfig: the study's preset and overrides, then the cell's variant,
    context, seed and the study's steps and threads."""
    env = get_env(cell.env)
    kv: dict[str, Any] = {
        **study.overrides,
        **dict(cell.variant),
        "seed": cell.seed,
        "threads": study.threads_per_cell,
    }
    if cell.context is not None:
        kv["context"] = cell.context
    if study.steps is not None:
        kv["steps"] = study.steps
    return resolve_config(study.preset, cell.model, env.obs_dim, env.act_dim, kv)


def _check_keys(doc: dict, source: str) -> None:
    for section, known in _KNOWN.items():
        table = doc if section == "" else doc.get(section, {})
        if not isinstance(table, dict):
            raise UserError(f"{source}: [{section}] must be a table")
        extra = set(table) - known
        if extra:
            raise UserError(
                f"{source}: unknown key(s) {', '.join(sorted(extra))} in [{section or 'top level'}]"
            )


def _seed(s: Any) -> bool:
    return isinstance(s, int) and not isinstance(s, bool) and s >= 0


def _int(src: str, section: str, table: dict, key: str, default: int) -> int:
    v = table.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool):
        raise UserError(f"{src}: [{section}] {key} must be an integer, got {v!r}")
    return v


def load_study(name_or_path: str) -> Study:
    """A shipped study by name, or a TOML file by path; every value checked."""
    shipped = shipped_studies()
    path = Path(name_or_path)
    if name_or_path in shipped and not path.exists():
        path = shipped[name_or_path]
    if not path.is_file():
        raise UserError(
            f"no study '{name_or_path}': give a .toml file or one of "
            f"{', '.join(sorted(shipped))} (dtbench study --list)"
        )
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path} is not valid TOML: {e}") from None
    src = str(path)
    _check_keys(doc, src)
    grid = doc.get("grid", {})

    def lst(key: str, default=None) -> list:
        v = grid.get(key, default)
        if v is None:
            raise UserError(f"{src}: [grid] needs '{key}'")
        if not isinstance(v, list) or not v:
            raise UserError(f"{src}: [grid] {key} must be a non-empty list")
        return v

    envs = [get_env(e).name for e in lst("envs")]
    levels = [check_level(v) for v in lst("levels")]
    models = lst("models")
    for m in models:
        name = m.get("model") if isinstance(m, dict) else m
        if not isinstance(name, str) or not known_model(name):
            raise UserError(
                f"{src}: unknown model '{name}' (built in: {', '.join(MODEL_NAMES)}; or an "
                "installed dtbench.models entry point, or package.module:Name)"
            )
    contexts = lst("contexts", [None])
    for k in contexts:
        if k is not None and (not isinstance(k, int) or k < 1):
            raise UserError(f"{src}: contexts must be positive integers, got {k!r}")
    seeds = lst("seeds", [0])
    if not all(_seed(s) for s in seeds):
        raise UserError(f"{src}: [grid] seeds must be non-negative integers, got {seeds}")
    variants = []
    for v in lst("variants", [{}]):
        if not isinstance(v, dict):
            raise UserError(f"{src}: each variant is a table of config overrides")
        parse_overrides([f"{k}={v[k]}" for k in v])  # names must be config keys
        if "context" in v and grid.get("contexts") is not None:
            raise UserError(
                f"{src}: variant {v} sets context, which [grid] contexts also sets: give K in "
                'one place (contexts, or a model table like {model = "dt", context = 1})'
            )
        variants.append(tuple(sorted(v.items())))
    train = doc.get("train", {})
    preset = train.get("preset", "cpu")
    if preset not in PRESETS:
        raise UserError(f"{src}: unknown preset '{preset}'")
    overrides = dict(train.get("set", {}))
    parse_overrides([f"{k}={overrides[k]}" for k in overrides])
    sweep = doc.get("sweep", {})
    data = doc.get("data", {})
    res = doc.get("resources", {})
    # a model given as a name runs at every context × variant; a model given as a table
    # ({model = "dt", context = 1, residual = "gated"}) is one configuration of its own, at
    # the grid's seeds or its own (seeds = [0, 1, 2]: an ablation at fewer seeds)
    # and on the grid's datasets or some of them (datasets = ["hopper-medium-replay"])
    grid_datasets = [f"{e}-{lv}" for e in envs for lv in levels]
    configs: list[tuple[str, int | None, tuple, list[int], list[str]]] = []
    for m in models:
        if isinstance(m, dict):
            own_keys = ("model", "context", "seeds", "datasets")
            rest = {k: v for k, v in m.items() if k not in own_keys}
            parse_overrides([f"{k}={rest[k]}" for k in rest])
            own = m.get("seeds", seeds)
            if not isinstance(own, list) or not own or not all(_seed(s) for s in own):
                raise UserError(
                    f"{src}: model {m['model']}: seeds must be a non-empty list of "
                    f"non-negative integers, got {own!r}"
                )
            where = m.get("datasets", grid_datasets)
            bad = [d for d in where if d not in grid_datasets] if isinstance(where, list) else 0
            if not isinstance(where, list) or not where or bad:
                raise UserError(
                    f"{src}: model {m['model']}: datasets must be a non-empty list of the "
                    f"grid's datasets ({', '.join(grid_datasets)}), got {bad or where!r}"
                )
            rest_items = tuple(sorted(rest.items()))
            configs.append((m["model"], m.get("context"), rest_items, own, where))
        else:
            configs += [(m, k, v, seeds, grid_datasets) for k in contexts for v in variants]
    cells = [
        Cell(e, lv, m, k, v, s)
        for e, lv, (m, k, v, own, where) in itertools.product(envs, levels, configs)
        if f"{e}-{lv}" in where
        for s in own
    ]
    study = Study(
        name=str(doc.get("name", path.stem)),
        description=str(doc.get("description", "")),
        cells=cells,
        datasets=[
            (e, lv)
            for e in envs
            for lv in levels
            if any(c.env == e and c.level == lv for c in cells)
        ],
        transitions=data.get("transitions"),
        data_seed=_int(src, "data", data, "seed", 0),
        policies=str(data.get("policies", DEFAULT_SET)),
        preset=preset,
        steps=train.get("steps"),
        overrides=overrides,
        targets=sweep.get("targets"),
        episodes=_int(src, "sweep", sweep, "episodes", 10),
        max_steps=sweep.get("max_steps"),
        bootstrap=_int(src, "report", doc.get("report", {}), "bootstrap", 300),
        threads_per_cell=_int(src, "resources", res, "threads_per_cell", 1),
        source=src,
        raw=doc,
    )
    for key, v in (
        ("transitions", study.transitions),
        ("steps", study.steps),
        ("max_steps", study.max_steps),
    ):
        if v is not None and (not isinstance(v, int) or v < 1):
            raise UserError(f"{src}: {key} must be a positive integer")
    if study.episodes < 1 or study.threads_per_cell < 1:
        raise UserError(f"{src}: episodes and threads_per_cell must be >= 1")
    if study.data_seed < 0:
        raise UserError(f"{src}: [data] seed must be >= 0")
    try:
        check_set(study.policies)
    except UserError as e:
        raise UserError(f"{src}: [data] policies: {e}") from None
    try:
        check_spec(study.targets)
    except UserError as e:
        raise UserError(f"{src}: [sweep] targets: {e}") from None
    for cell in cells:  # every cell's config, before any dataset is collected
        try:
            cell_config(study, cell)
        except UserError as e:
            raise UserError(f"{src}: cell {cell.name}: {e}") from None
    return study
