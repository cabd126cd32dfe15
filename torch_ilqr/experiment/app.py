"""Running a Hydra app: seeding and dtype at the start of a job, and the job wrapper.

An app module defines ``run(cfg, out_dir) -> dict`` (callable from tests with any folder);
its script in ``experiments/`` is a ``@hydra.main`` function that calls ``run_job(cfg, run)``.
"""

from __future__ import annotations

import logging
import random
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from torch_ilqr.experiment.builders import ConfigError
from torch_ilqr.experiment.config import register_configs
from torch_ilqr.experiment.outputs import save_results
from torch_ilqr.experiment.summarize import job_status
from torch_ilqr.experiment.threads import apply_threads

log = logging.getLogger("torch_ilqr.experiments")
register_configs()

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def setup(cfg: DictConfig) -> torch.dtype:
    """Seed every RNG and fix dtype/threads at the start of a job (joblib reuses workers)."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)  # noqa: NPY002 - the global RNG other code may draw from
    random.seed(cfg.seed)
    if cfg.dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {cfg.dtype!r}")
    torch.set_default_dtype(DTYPES[cfg.dtype])
    apply_threads(cfg.threads)
    return DTYPES[cfg.dtype]


def finished_results(out_dir: Path) -> dict | None:
    """The job's results.json when it says the job finished (summarize's status "ok")."""
    status, results, _ = job_status(Path(out_dir))
    return results if status == "ok" else None


def run_job(cfg: DictConfig, run: Callable[[DictConfig, Path], dict]) -> dict:
    """``run(cfg, <Hydra's output dir>)``; a failing job leaves results.json with its error.

    With ``resume=true`` a job whose results.json says it finished is skipped.
    """
    from hydra.core.hydra_config import HydraConfig

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    if cfg.get("resume", False) and (done := finished_results(out_dir)) is not None:
        log.info("resume: %s finished before; skipped", out_dir)
        return done
    try:
        return run(cfg, out_dir)
    except ConfigError as exc:
        save_results(out_dir, {"status": "failed", "error": f"invalid config: {exc}"})
        log.error("invalid config: %s", exc)
        raise SystemExit(f"invalid config: {exc}") from None
    except Exception as exc:
        save_results(out_dir, {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc()})
        raise
