"""The thesis's experiments by name: `uavjax eval +experiment=NAME` sets `study: NAME`, and
the eval job runs `STUDIES[NAME]` instead of the encounter batch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from . import chapter2, chapter3, chapter4


@dataclass(frozen=True)
class Study:
    """One experiment: `key`, the config node of its settings (`horizon.*`, `grid.*`);
    `config`, their frozen dataclass; `run(config, out_dir, seed, progress, plot) -> summary`,
    which writes its tables and figures into out_dir and reuses finished pieces on a rerun."""

    key: str
    config: type
    run: Callable


STUDIES = {
    "ch2": Study("ch2", chapter2.Chapter2Config, chapter2.run_chapter2),
    "ch3_formations": Study("horizon", chapter3.Chapter3Config, chapter3.run_chapter3),
    "ch4": Study("grid", chapter4.Chapter4Config, chapter4.run_chapter4),
}
