"""Names of what the package ships: policy files (``E1``, ``seeds/E1_1``, ``E2_std``) and DAgger
labels (``E1``), resolved to their files in ``ks_torchrl/data``.

Examples:
    >>> shipped_policy("E2").name, shipped_policy("seeds/E2_1").name
    ('E2.pt', 'E2_1.pt')
    >>> shipped_policy("no_such_policy") is None
    True
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

POLICIES_DIR = Path(str(resources.files("ks_torchrl") / "data" / "policies"))
LABELS_DIR = Path(str(resources.files("ks_torchrl") / "data" / "labels"))

#: Shipped policies that were renamed: the old name still loads the same file.
RENAMED_POLICIES = {"E1_seed": "E1_std", "E2_seed": "E2_std", "E3_seed": "E3_std"}


def shipped_policy(name: str) -> Path | None:
    """Path of the policy shipped for target ``name`` (E1, E2, E3, E1_std, seeds/E1_1, ...), or ``None``."""
    name = RENAMED_POLICIES.get(name, name)
    path = POLICIES_DIR / f"{name}.pt"
    return path if name and path.is_file() else None


def policy_file(source) -> Path | None:
    """The policy file ``source`` names: a path that exists, or a shipped policy's name; ``None`` if neither."""
    return Path(source) if Path(source).exists() else shipped_policy(str(source))


def shipped_labels(name: str) -> Path | None:
    """Path of the DAgger labels shipped for target ``name`` (``ks_torchrl/data/labels/<name>.pt``), or ``None``."""
    path = LABELS_DIR / f"{name}.pt"
    return path if name and "/" not in name and path.is_file() else None


def labels_file(source: str) -> Path | None:
    """The labels file ``distill.labels`` names: a path, or a shipped target's labels; ``None`` if neither."""
    if Path(source).is_file():
        return Path(source).resolve()
    return shipped_labels(source)


def shipped_label_names() -> list[str]:
    return sorted(p.stem for p in LABELS_DIR.glob("*.pt"))


__all__ = ["LABELS_DIR", "POLICIES_DIR", "RENAMED_POLICIES", "labels_file", "policy_file", "shipped_label_names",
           "shipped_labels", "shipped_policy"]
