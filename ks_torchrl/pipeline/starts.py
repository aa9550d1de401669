"""The user's own starts of an evaluation: ``(n, N)`` arrays of states in ``.npy`` files, read as a
:class:`~ks_torchrl.plant.initial.StateList` and written back (``ks-torchrl evaluate starts=``,
``save_starts=``). A file that cannot be read or written is a ValueError whose one-line message
names it as ``starts=<path>`` or ``save_starts=<path>``.

Examples:
    >>> import tempfile, torch
    >>> path = tempfile.mkdtemp() + "/starts.npy"
    >>> check_writable(path)
    >>> save_starts(path, torch.zeros(3, 64))
    >>> read_starts(path, 64).sample(3, None).shape
    torch.Size([3, 64])
    >>> read_starts(path, 32)
    Traceback (most recent call last):
    ...
    ValueError: starts=...: states must have shape (n, 32) (one start of the 32 grid values a row), got (3, 64)
"""
import os
from pathlib import Path

import numpy as np

from ..envs.make import target_state
from ..plant.initial import StateList


def state_size(cfg) -> int:
    """Grid values of one state of ``cfg``'s system (the N of the ``(n, N)`` starts)."""
    return int(target_state(cfg).shape[-1])


def read_starts(path: str, size: int) -> StateList:
    """The ``(n, size)`` states of the ``.npy`` file ``path`` as a :class:`StateList`; a file that
    cannot be read or holds no such array is a ValueError naming it."""
    try:
        with open(path, "rb") as f:
            magic = f.read(len(np.lib.format.MAGIC_PREFIX))
            if magic != np.lib.format.MAGIC_PREFIX:
                kind = "a .npz archive, not a .npy file" if magic.startswith(b"PK") else "not a .npy file"
                raise ValueError(f"starts={path}: {kind} (write one with numpy.save)")
            f.seek(0)
            states = np.lib.format.read_array(f, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"starts={path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"starts={path}: a directory, not a .npy file") from None
    except OSError as err:
        raise ValueError(f"starts={path}: cannot read it: {err.strerror or err}") from None
    except ValueError as err:
        if str(err).startswith(f"starts={path}"):
            raise
        message = "; ".join(line.strip() for line in str(err).splitlines() if line.strip())
        raise ValueError(f"starts={path}: not a readable .npy array: {message}") from None
    if states.dtype.kind not in "fiu":
        raise ValueError(f"starts={path}: the array must hold real numbers, got dtype {states.dtype}")
    try:
        return StateList(states, size=size)
    except ValueError as err:
        raise ValueError(f"starts={path}: {err}") from None


def check_writable(path: str) -> None:
    """A ValueError naming ``save_starts=path`` when its folder is missing or not writable (checked
    before the evaluation runs)."""
    folder = Path(path).resolve().parent
    if Path(path).is_dir():
        raise ValueError(f"save_starts={path}: a directory, not a file name")
    if not folder.is_dir():
        raise ValueError(f"save_starts={path}: no such folder {str(folder)!r}")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"save_starts={path}: folder {str(folder)!r} is not writable")


def save_starts(path: str, starts) -> None:
    """``starts`` (an ``(n, N)`` tensor: the starts an evaluation returns) as a float64 ``.npy`` file."""
    try:
        with open(path, "wb") as f:
            np.save(f, starts.numpy().astype(np.float64))
    except OSError as err:
        raise ValueError(f"save_starts={path}: cannot write it: {err.strerror or err}") from None
