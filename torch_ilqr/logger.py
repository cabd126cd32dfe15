"""Solver callbacks.  The solver calls ``on_iteration(it, cost (B,), info)`` for the initial
guess (it = 0) and after every iteration, and ``on_finish(result)`` at the end; it knows
nothing of TensorBoard (``torch_ilqr.experiment.tensorboard.TensorBoardLogger`` implements
this protocol for a SummaryWriter)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from torch import Tensor


class Logger(Protocol):
    def on_iteration(self, iteration: int, cost: Tensor, info: Mapping[str, Any]) -> None: ...

    def on_finish(self, result) -> None: ...


_MOVED = ("TensorBoardLogger", "flatten_hparams", "write_hparams")


def __getattr__(name: str):
    """The TensorBoard helpers moved to the experiment kit; old imports keep working."""
    if name in _MOVED:
        from torch_ilqr.experiment import tensorboard

        return getattr(tensorboard, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
