"""Where a model comes from: built in, an installed package's `dtbench.models` entry point,
or `package.module:Name`. Torch-free: classes are imported only when a model is built.

Every model, built-in or not, is an `nn.Module` built as `Model(cfg: ModelConfig)` with
`forward`, `predict_last` and `uses_rtg` (docs/extending.md).
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from importlib import metadata

from dtbench.errors import UserError

BUILTIN = {
    "dt": "dtbench.models.dt:DecisionTransformer",
    "ddt": "dtbench.models.ddt:StateActionTransformer",
    "bc": "dtbench.models.ddt:StateActionTransformer",
    "rvs": "dtbench.models.rvs:RvS",
    "edt": "dtbench.models.edt:ElasticDT",
}
GROUP = "dtbench.models"
_REF = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass(frozen=True)
class ModelSource:
    name: str  # what a run.json and a study file call it
    target: str  # module:attribute
    source: str  # built-in | entry point | module
    package: str | None = None  # the distribution that provides it
    version: str | None = None

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=GROUP)}


def known(name: str) -> bool:
    """Cheap: a built-in name, an installed entry point, or a module:Name reference."""
    return name in BUILTIN or bool(_REF.match(name)) or name in _entry_points()


def resolve(name: str) -> ModelSource:
    if name in BUILTIN:
        from dtbench import __version__

        return ModelSource(name, BUILTIN[name], "built-in", "dtbench", __version__)
    eps = _entry_points()
    if name in eps:
        ep = eps[name]
        dist = ep.dist
        return ModelSource(
            name,
            ep.value,
            "entry point",
            dist.metadata["Name"] if dist else None,
            dist.version if dist else None,
        )
    if _REF.match(name):
        return ModelSource(name, name, "module", name.split(":")[0].split(".")[0])
    tried = f"built-in {', '.join(BUILTIN)}; entry points {', '.join(eps) or 'none'}"
    raise UserError(
        f"unknown model '{name}': not built in, not an entry point ({tried}), "
        "and not a package.module:Name reference"
    )


def load_class(name: str, recorded: dict | None = None):
    """The model class for `name`; `recorded` is a run's model_source, for the message when
    its package is gone."""
    src = resolve(name)
    module, _, attr = src.target.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as e:
        pkg = (recorded or {}).get("package") or src.package or module
        ver = (recorded or {}).get("version")
        need = f"{pkg} {ver}" if ver else pkg
        raise UserError(
            f"model '{name}' needs package {need}, which cannot be imported ({e}): install it"
        ) from None
    except AttributeError:
        raise UserError(f"model '{name}': module {module} has no {attr}") from None
    except Exception as e:  # a plugin that raises on import
        raise UserError(
            f"model '{name}': importing {module} failed: {type(e).__name__}: {e}"
        ) from None


def listing() -> list[ModelSource]:
    """Every model dtbench can train: built-ins, then installed entry points."""
    return [resolve(n) for n in BUILTIN] + [resolve(n) for n in sorted(_entry_points())]
