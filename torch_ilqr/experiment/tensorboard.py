"""TensorBoard output: a solver logger writing per-iteration costs, and hparams summaries.

Nothing here imports TensorBoard at module load: the writer is the caller's
``torch.utils.tensorboard.SummaryWriter``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor


class TensorBoardLogger:
    """Writes a solve's per-iteration costs under ``prefix/`` of a SummaryWriter.

    Scalars: ``{prefix}/cost_best``, ``{prefix}/cost_mean``, ``{prefix}/active``, and
    ``{prefix}/cost/member_{i}`` for batches of at most ``per_member`` members; at the end
    ``{prefix}/final_cost_best`` and ``{prefix}/iterations_max``.  Step = iLQR iteration.
    Implements the solver's ``torch_ilqr.logger.Logger`` protocol.
    """

    def __init__(self, writer, prefix: str = "ilqr", per_member: int = 8):
        self.writer = writer
        self.prefix = prefix
        self.per_member = int(per_member)

    def on_iteration(self, iteration: int, cost: Tensor, info: Mapping[str, Any]) -> None:
        w, p = self.writer, self.prefix
        c = cost.detach().double().cpu()
        w.add_scalar(f"{p}/cost_best", float(c.min()), iteration)
        w.add_scalar(f"{p}/cost_mean", float(c.mean()), iteration)
        if "active" in info:
            w.add_scalar(f"{p}/active", float(info["active"]), iteration)
        if c.numel() <= self.per_member:
            for i, v in enumerate(c.tolist()):
                w.add_scalar(f"{p}/cost/member_{i}", v, iteration)

    def on_finish(self, result) -> None:
        cost = result.cost.detach().double().cpu().reshape(-1)
        step = int(result.iterations.max())
        self.writer.add_scalar(f"{self.prefix}/final_cost_best", float(cost.min()), step)
        self.writer.add_scalar(f"{self.prefix}/iterations_max", float(step), step)


def flatten_hparams(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted keys with TensorBoard-safe values (int/float/str/bool; lists become strings)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_hparams(value, f"{name}."))
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[name] = "None" if value is None else value
        else:
            out[name] = str(value)
    return out


def write_hparams(writer, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
    """hparams and final metrics into the writer's own run (no second timestamped run)."""
    from torch.utils.tensorboard.summary import hparams as hparams_summary

    exp, ssi, sei = hparams_summary(dict(hparams), dict(metrics))
    for summary in (exp, ssi, sei):
        writer.file_writer.add_summary(summary)
    for key, value in metrics.items():
        writer.add_scalar(key, value)
