import torch
from tensordict import TensorDictBase


def reset_mask(tensordict: TensorDictBase | None, batch_size: torch.Size, device) -> torch.Tensor:
    """Boolean ``batch_size`` mask of the plants being reset (all of them when no ``"_reset"`` is given)."""
    if tensordict is not None and "_reset" in tensordict.keys():
        return tensordict.get("_reset").reshape(*batch_size, -1).any(-1).to(device)
    return torch.ones(batch_size, dtype=torch.bool, device=device)
