"""One job's outputs under its run directory: results.json, figures (PNG and TensorBoard),
scalars, and the hparams with the final metrics."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from torch_ilqr.experiment.tensorboard import TensorBoardLogger, flatten_hparams, write_hparams


def timed(fn: Callable, *args, **kwargs):
    """(fn(*args, **kwargs), wall seconds)."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def to_jsonable(value):
    """Tensors and arrays as lists, non-finite floats as strings ("inf", "nan")."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return to_jsonable(value.detach().cpu().tolist())
    if isinstance(value, (np.ndarray, np.generic)):
        return to_jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def save_results(out_dir: Path, results: dict, name: str = "results.json") -> Path:
    path = Path(out_dir) / name
    path.write_text(json.dumps(to_jsonable(results), indent=2))
    return path


class Outputs:
    """One job's outputs: a TensorBoard writer (or none), figures, results."""

    def __init__(self, cfg: DictConfig, out_dir: Path):
        self.cfg = cfg
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.writer = None
        if cfg.logger.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(self.dir / "tb"))

    def solver_logger(self, prefix: str):
        if self.writer is None:
            return None
        return TensorBoardLogger(self.writer, prefix, per_member=self.cfg.logger.per_member)

    def figure(self, fig, name: str) -> None:
        """Save as ``name.png`` and log to TensorBoard under ``figures/name``."""
        if not self.cfg.logger.figures:
            return
        fig.savefig(self.dir / f"{name}.png", dpi=120)
        if self.writer is not None:
            self.writer.add_figure(f"figures/{name}", fig, close=False)
        import matplotlib.pyplot as plt

        plt.close(fig)

    def scalar(self, tag: str, value: float, step: int = 0) -> None:
        if self.writer is not None:
            self.writer.add_scalar(tag, float(value), step)

    def finish(self, results: dict, metrics: dict[str, float]) -> None:
        save_results(self.dir, results)
        if self.writer is not None:
            hp = flatten_hparams(OmegaConf.to_container(self.cfg, resolve=True))
            write_hparams(self.writer, hp, {f"hparam/{k}": float(v) for k, v in metrics.items()})
            self.writer.close()
