"""The one-line checks of recipe values that the schema's sections share, and the error they raise.

Examples:
    >>> choice("env.reward", "cost", ("distance", "log_distance"))
    Traceback (most recent call last):
    ...
    ks_torchrl.pipeline.checks.RecipeError: env.reward='cost' is not valid; valid values: distance, log_distance
"""
from __future__ import annotations

from .shipped import labels_file, policy_file, shipped_label_names


class RecipeError(ValueError):
    """A recipe or override that does not fit the schema."""


def choice(key: str, value, valid) -> None:
    if value not in valid:
        raise RecipeError(f"{key}={value!r} is not valid; valid values: {', '.join(map(str, valid))}")


def positive(section: str, values, keys) -> None:
    for key in keys:
        if not values[key] > 0:
            raise RecipeError(f"{section}.{key}={values[key]} must be positive")


def non_negative(section: str, values, keys) -> None:
    for key in keys:
        if values[key] < 0:
            raise RecipeError(f"{section}.{key}={values[key]} must be >= 0")


def unit_interval(section: str, values, keys) -> None:
    for key in keys:
        if not 0 <= values[key] <= 1:
            raise RecipeError(f"{section}.{key}={values[key]} must be in [0, 1]")


def check_init(key: str, source: str) -> None:   # apg.init, shac.init: a policy file or a shipped name
    if source and policy_file(source) is None:
        raise RecipeError(f"{key}={source!r}: no such policy file or shipped policy")


def require_labels(source: str):
    """The labels file ``distill.labels`` names (:func:`~ks_torchrl.pipeline.shipped.labels_file`), or a RecipeError."""
    path = labels_file(source)
    if path is None:
        raise RecipeError(f"distill.labels={source!r}: no such labels file or shipped target "
                          f"(shipped: {', '.join(shipped_label_names()) or 'none'})")
    return path


def check_seed(cfg) -> None:
    """The top-level ``seed``: a non-negative integer (numpy's generators refuse a negative one)."""
    if cfg.seed < 0:
        raise RecipeError(f"seed={cfg.seed!r} must be a non-negative integer")


__all__ = ["RecipeError", "check_init", "check_seed", "choice", "non_negative", "positive", "require_labels", "unit_interval"]
