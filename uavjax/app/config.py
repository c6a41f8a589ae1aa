"""Hydra structured configs for `uavjax eval`, derived from the frozen config dataclasses.

The frozen dataclasses (`ScenarioConfig`, `AdsbConfig`, ...) are the one source of every
field, default and check. Hydra needs mutable dataclasses with list-typed sequences, so
`schema(cls)` derives a twin for the ConfigStore, and `to_static(cls, node)` turns the
composed config back into the frozen, hashable object the jitted code takes (running its
checks, whose messages name the field). A typo in an override is an error because the
schema puts every group in struct mode.
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from ..sim.adsb import AdsbConfig
from ..sim.safety import SafetyConfig
from ..sim.scenario import ScenarioConfig
from ..sim.setup import PlannerConfig
from ..sim.tracking import TrackerConfig
from ..studies.chapter2 import Chapter2Config
from ..studies.chapter3 import Chapter3Config
from ..studies.chapter4 import Chapter4Config
from ..studies.falsify import FalsifyConfig
from ..studies.importance import ImportanceConfig


def _is_tuple(tp) -> bool:
    return typing.get_origin(tp) is tuple


@lru_cache(maxsize=None)
def schema(cls: type) -> type:
    """A mutable dataclass with the fields and defaults of frozen dataclass `cls`;
    tuples become lists, nested config dataclasses become their schemas."""
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(tp):
            sub = schema(tp)
            fields.append((f.name, sub, field(default_factory=lambda sub=sub, d=default: sub(**_plain(d)))))
        elif _is_tuple(tp):
            args = [a for a in typing.get_args(tp) if a is not Ellipsis]
            elem = args[0] if args else Any
            fields.append((f.name, List[elem], field(default_factory=lambda d=default: list(d))))
        else:
            fields.append((f.name, tp, field(default=default)))
    return dataclasses.make_dataclass(cls.__name__ + "Schema", fields)


def _plain(obj) -> dict:
    """A frozen config instance as keyword arguments for its schema."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = schema(type(v))(**_plain(v))
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def encounter_settings(cfg, cls: type, key: str, what: str):
    """The frozen `cls` of `cfg.<key>` for a job that works on the encounter family's draws
    (`what` it does with them); a bad value, or another scenario family, exits with one line."""
    try:
        settings = to_static(cls, cfg[key])
    except (ValueError, TypeError) as e:
        fail(str(e).splitlines()[0])
    if cfg.scenario.family != "encounter":
        fail(f"scenario.family: {what} the encounter family's draws, got {cfg.scenario.family!r}")
    return settings


def to_static(cls: type, node: Any):
    """The frozen `cls` built from a composed config node (lists -> tuples, recursively)."""
    data = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        v, tp = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(tp):
            v = to_static(tp, v)
        elif _is_tuple(tp):
            v = tuple(v)
        kwargs[f.name] = v
    return cls(**kwargs)


@dataclass
class VerifySchema:
    """`verify.*` of `uavjax eval`: which plans SCIP certifies (`sample`: those of the first
    N scenarios, or "all"), each within `time_limit` s to `gap`, warm-started from the
    repaired plan or cold (`path`), on `backend` (serial | pool | ray) with `workers`
    processes or Ray CPUs (0: every CPU); `ray_address`: "auto" joins the running Ray
    cluster, "" starts a local one."""

    sample: Any = 16
    time_limit: float = 20.0
    gap: float = 1e-4
    path: str = "warm"
    backend: str = "pool"
    workers: int = 0
    ray_address: str = ""


@dataclass
class EvalSchema:
    """Top level of `uavjax eval` (stable keys: n_scenarios, seed, scenario=, planner=, verify.*)."""

    n_scenarios: int = 1024
    seed: int = 0
    chunk_size: int = 1024
    progress: bool = True
    plot: bool = True
    plot_scenarios: int = 4
    resume: bool = True
    scenario: Any = MISSING
    planner: Any = MISSING
    adsb: Any = MISSING
    tracking: Any = MISSING
    safety: Any = MISSING
    verify: VerifySchema = field(default_factory=VerifySchema)
    study: Optional[str] = None  # +experiment=NAME sets it: run studies.STUDIES[NAME] instead of the batch
    grid: Any = field(default_factory=lambda: schema(Chapter4Config)())  # the settings of study ch4
    horizon: Any = field(default_factory=lambda: schema(Chapter3Config)())  # the settings of study ch3_formations
    ch2: Any = field(default_factory=lambda: schema(Chapter2Config)())  # the settings of study ch2


@dataclass
class SearchJobSchema:
    """The keys `uavjax falsify` and `uavjax risk` share: the eval's groups and the run's."""

    seed: int = 0
    progress: bool = True
    plot: bool = True
    resume: bool = True
    scenario: Any = MISSING
    planner: Any = MISSING
    adsb: Any = MISSING
    tracking: Any = MISSING
    safety: Any = MISSING


@dataclass
class FalsifyJobSchema(SearchJobSchema):
    """Top level of `uavjax falsify`: the shared keys and the search's settings."""

    falsify: Any = field(default_factory=lambda: schema(FalsifyConfig)())


@dataclass
class RiskJobSchema(SearchJobSchema):
    """Top level of `uavjax risk`: the shared keys and the estimator's settings."""

    importance: Any = field(default_factory=lambda: schema(ImportanceConfig)())


GROUPS = {
    "scenario": ScenarioConfig,
    "planner": PlannerConfig,
    "adsb": AdsbConfig,
    "tracking": TrackerConfig,
    "safety": SafetyConfig,
}


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="eval_schema", node=EvalSchema)
    cs.store(name="falsify_schema", node=FalsifyJobSchema)
    cs.store(name="risk_schema", node=RiskJobSchema)
    for group, cls in GROUPS.items():
        cs.store(group=group, name=f"{group}_schema", node=schema(cls))


def conf_dir() -> str:
    """The configuration folder: the installed package `uavjax.conf`, or conf/ beside the
    source tree when run from a checkout without installing."""
    try:
        import uavjax.conf as conf

        return str(Path(conf.__file__).parent)
    except ImportError:
        return str(Path(__file__).resolve().parents[2] / "conf")


def fail(message: str, code: int = 2):
    """One line of error and a non-zero exit: how `uavjax eval` and `uavjax falsify` report
    bad input (named after the command being run: `uavjax falsify` or Hydra's argv of it)."""
    command = "falsify" if "falsify" in " ".join(sys.argv[:2]) else "eval"
    print(f"uavjax {command}: error: {message}", file=sys.stderr)
    raise SystemExit(code)
