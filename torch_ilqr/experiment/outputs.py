"""One job's outputs under its run directory: results.json, figures (PNG and TensorBoard),
scalars, and the hparams with the final metrics."""

from __future__ import annotations

import fcntl
import functools
import hashlib
import io
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from torch_ilqr.experiment.progress import Phases
from torch_ilqr.experiment.tensorboard import TensorBoardLogger, flatten_hparams, write_hparams

log = logging.getLogger("torch_ilqr.experiments")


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


def atomic_write(path: Path, data: str | bytes) -> Path:
    """Write to a temporary file beside ``path``, then rename it over ``path``: a reader (or a
    kill mid-write) sees the old file or the new one, never a truncated one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_results(out_dir: Path, results: dict, name: str = "results.json") -> Path:
    """``results`` as JSON under ``out_dir``, written atomically."""
    return atomic_write(Path(out_dir) / name, json.dumps(to_jsonable(results), indent=2))


def cached(cache_dir: str, name: str, key: dict, compute: Callable[[], tuple]) -> tuple:
    """``compute()`` (a tuple of tensors, numbers, strings, lists and dicts), stored on disk
    under the SHA-256 of ``key`` (JSON) and read back when the same key comes again; a job
    that asks while another computes it waits for that one (a file lock)."""
    text = json.dumps(key, sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:20]
    path = Path(os.path.expanduser(cache_dir)) / f"{name}-{digest}.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # jobs running side by side compute it once
        if path.exists():
            stored = torch.load(path, weights_only=True)
            if stored.get("key") == text:
                log.info("%s: read from the cache %s", name, path)
                return tuple(stored["value"])
        value = compute()
        buffer = io.BytesIO()
        torch.save({"key": text, "value": list(value)}, buffer)
        atomic_write(path, buffer.getvalue())
    log.info("%s: written to the cache %s", name, path)
    return value


# the solver's attributes that change its answer or its timings (a cache key holds them all)
def solver_options(solver) -> dict:
    """Every answer-changing option of a ``ti.ILQR`` as JSON-ready values (tensors as lists,
    option objects by their repr)."""
    def plain(value):
        if isinstance(value, torch.Tensor):
            return value.tolist()
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        return repr(value)
    return {name: plain(value) for name, value in solver.options().items()}


@functools.cache
def library_fingerprint() -> dict:
    """The package version and a SHA-256 of the library's own sources (not the experiment
    kit's): a cached result of older code is never reused."""
    import torch_ilqr

    root = Path(torch_ilqr.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if "experiment" in path.relative_to(root).parts:
            continue
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return {"version": torch_ilqr.__version__, "sources": digest.hexdigest()[:20]}


class Outputs:
    """One job's outputs: a TensorBoard writer (or none), figures, results."""

    def __init__(self, cfg: DictConfig, out_dir: Path):
        self.cfg = cfg
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.writer = None
        self.phases = Phases()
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

    def phase(self, name: str):
        """``with out.phase("name"):`` logs its start and end and records its seconds."""
        return self.phases(name)

    def scalar(self, tag: str, value: float, step: int = 0) -> None:
        """A TensorBoard scalar; non-finite values (a blown-up ROM) stay in results.json."""
        if self.writer is not None and math.isfinite(value):
            self.writer.add_scalar(tag, float(value), step)

    def finish(self, results: dict, metrics: dict[str, float]) -> None:
        """results.json (with ``phase_s``, the seconds of each phase) and the hparams."""
        if self.phases.seconds:
            results.setdefault("phase_s", dict(self.phases.seconds))
        results.setdefault("status", "ok")
        save_results(self.dir, results)
        if self.writer is not None:
            hp = flatten_hparams(OmegaConf.to_container(self.cfg, resolve=True))
            write_hparams(self.writer, hp, {f"hparam/{k}": float(v) for k, v in metrics.items()
                                         if math.isfinite(float(v))})
            self.writer.close()
