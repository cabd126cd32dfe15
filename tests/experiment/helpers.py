"""Running the Hydra apps in tests: compose a config, run an app in-process or in a subprocess,
find (and kill) a sweep's job process, summarize a sweep, read TensorBoard scalars back."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from torch_ilqr.experiment.config import register_configs

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
register_configs()

# app -> the kit function its experiments/ script runs
RUNS = {"burgers": "burgers:run_main", "burgers_hsv": "burgers:run_hsv",
        "burgers_open_loop": "burgers:run_open_loop",
        "burgers_closed_loop": "burgers:run_closed_loop", "pendulum": "lowdim:run_pendulum",
        "two_link_arm": "lowdim:run_two_link_arm", "burgers_feedback": "feedback:run",
        "burgers_robustness": "robustness:run", "coarse_to_fine": "coarse_to_fine:run",
        "scaling": "scaling.app:run", "large_scale": "large_scale:run",
        "burgers_rom_comparison": "rom_comparison:run",
        "learn_burgers": "learn:run",
        "pendulum_torque_limit": "saturation:run_pendulum",
        "burgers_saturation": "saturation:run_burgers", "pde2d": "pde2d:run"}


def compose_app(name, overrides=(), **options):
    """``options`` go to hydra.compose (e.g. return_hydra_config=True)."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return compose(name, overrides=list(overrides), **options)


def app_run(app: str):
    module, fn = RUNS[app].split(":")
    return getattr(importlib.import_module(f"torch_ilqr.experiment.{module}"), fn)


def run_in_process(app: str, tmp_path, *overrides) -> dict:
    """compose + the app's run(cfg, out_dir), without Hydra's job machinery or a new Python."""
    threads, dtype = torch.get_num_threads(), torch.get_default_dtype()
    try:
        app_run(app)(compose_app(app, list(overrides)), tmp_path)
    finally:  # the app's setup() set its own
        torch.set_num_threads(threads)
        torch.set_default_dtype(dtype)
    return json.loads((Path(tmp_path) / "results.json").read_text())


def app_command(app, *overrides, multirun=False) -> tuple[list[str], dict]:
    """The command line and environment of experiments/<app>.py: this checkout's torch_ilqr
    and launcher plugin first on the path, whatever the venv has installed."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, HYDRA_FULL_ERROR="1", PYTHONPATH=path)
    cmd = [sys.executable, str(REPO / "experiments" / f"{app}.py")]
    return cmd + (["-m"] if multirun else []) + list(overrides), env


def run_app(app, *overrides, multirun=False, check=True):
    """experiments/<app>.py in a subprocess (Hydra's job machinery included)."""
    cmd, env = app_command(app, *overrides, multirun=multirun)
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{app} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def descendants(pid: int) -> list[int]:
    """Every process below pid (Linux /proc): a launcher's job may run in a grandchild."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    children = [int(c) for c in path.read_text().split()] if path.exists() else []
    return [d for c in children for d in (c, *descendants(c))]


def opens(pid: int, needle: str) -> bool:
    """Whether process pid has a file open whose path contains needle (its job log)."""
    try:
        return any(needle in os.readlink(fd) for fd in Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return False


def job_process(proc: subprocess.Popen, needle: str, timeout_s: float = 120) -> int | None:
    """The pid of the job of sweep ``proc`` whose open log path contains ``needle``, polled
    every 50 ms while the sweep runs (None when it never showed up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        pid = next((c for c in descendants(proc.pid) if opens(c, needle)), None)
        if pid is not None:
            return pid
        time.sleep(0.05)
    return None


def summarize_sweep(sweep: Path, *args: str) -> subprocess.CompletedProcess:
    """experiments/summarize.py on a sweep folder, in a subprocess; asserts it succeeded."""
    _, env = app_command("summarize")
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / "summarize.py"),
                           str(sweep), *args], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc


def read_scalars(tb_dir: Path, tag: str) -> list[float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0})
    ea.Reload()
    return [e.value for e in ea.Scalars(tag)]
