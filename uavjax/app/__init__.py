"""What a person touches: the `uavjax` command (`cli`), the eval job (`eval_job`), the
falsification job (`falsify_job`), their typed Hydra configuration (`config`), the
certified sample and the figures."""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".cli": ("main",),
    ".eval_job": ("evaluate_run",),
    ".falsify_job": ("falsify",),
})
