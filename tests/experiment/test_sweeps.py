"""Sweeps a user can trust: a killed job loses only itself, resume skips finished jobs,
results.json is written atomically, and summarize counts every job of the sweep."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.experiment.helpers import REPO, app_command, job_process, run_app, summarize_sweep
from torch_ilqr.experiment.summarize import main as summarize

TINY = ["system.n=24", "system.horizon=40", "rom.order=3", "rom.method=bt",
        "closed_loop.fom_baseline=false", "solver.progress=false", "logger.tensorboard=false",
        "logger.figures=false"]

WRITER = """
import json, sys
from pathlib import Path
from torch_ilqr.experiment.outputs import save_results
path, i = Path(sys.argv[1]), 0
payload = "x" * 50_000_000
print("writing", flush=True)
while True:  # 50 MB results, rewritten until killed
    i += 1
    save_results(path.parent, {"round": i, "payload": payload})
"""


def test_a_writer_killed_mid_write_leaves_a_whole_results_json(tmp_path):
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"round": 0}))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for delay in (0.3, 0.55, 0.8, 1.05):  # a plain write_text left a torn file at most kills
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], env=env,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline() == "writing\n"
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        data = json.loads(path.read_text())  # the old file or a new one, never a torn one
        assert data["round"] == 0 or len(data["payload"]) == 50_000_000
    assert not list(tmp_path.glob("results.json?*"))


def _fake_sweep(root: Path, task: list[str], jobs: dict[str, tuple[list[str], dict | None]]):
    """multirun.yaml of a basic sweep with ``task`` overrides, and job folders named as given:
    (overrides, results or None for a job that never wrote any)."""
    hydra = {"sweeper": {"_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper",
                         "max_batch_size": None, "params": None},
             "overrides": {"task": task},
             "job": {"config": {"override_dirname": {"exclude_keys": ["resume"]}}}}
    root.mkdir(parents=True)
    (root / "multirun.yaml").write_text(yaml.safe_dump({"hydra": hydra}))
    for name, (overrides, results) in jobs.items():
        (root / name / ".hydra").mkdir(parents=True)
        (root / name / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        if results is not None:
            (root / name / "results.json").write_text(json.dumps(results))


def _both(cost):
    return {"bt": {"fom_cost": cost, "iterations": 3}, "lqgbt": {"fom_cost": cost + 1.0}}


def test_summarize_counts_every_job_and_reads_rom_both(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    _fake_sweep(sweep, ["rom.order=1,3,5,7", "seed=0"], {
        "a": (["rom.order=1", "seed=0"], _both(10.0)),
        "b": (["rom.order=3", "seed=0"], {"status": "failed", "error": "ValueError: order"}),
        "c": (["rom.order=5", "seed=0"], None),  # killed: started, never wrote results
    })  # rom.order=7 never started
    assert summarize([str(sweep)]) == 0  # the defaults: --y "{rom.method}.fom_cost", rom=both
    out = capsys.readouterr().out
    assert "4 jobs: 1 ok, 1 failed, 2 missing." in out
    assert "| bt | 1 | 10 |" in out and "| lqgbt | 1 | 11 |" in out
    import csv

    with open(sweep / "summary.csv") as f:
        rows = {r["rom.order"]: r for r in csv.DictReader(f)}
    assert {k: r["status"] for k, r in rows.items()} == {
        "1": "ok", "3": "failed", "5": "missing", "7": "missing"}
    assert "never started" in rows["7"]["note"] and "killed" in rows["5"]["note"]


def test_summarize_fails_clearly_on_a_metric_that_is_nowhere(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    _fake_sweep(sweep, ["rom.order=1,3"], {"a": (["rom.order=1"], _both(1.0)),
                                           "b": (["rom.order=3"], _both(2.0))})
    assert summarize([str(sweep), "--y", "{rom.method}.fom_cots"]) == 2
    err = capsys.readouterr().err
    assert "'{rom.method}.fom_cots'" in err and "bt.fom_cost" in err and "2 ok" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert summarize([str(empty)]) == 2
    assert "no jobs" in capsys.readouterr().err


@pytest.mark.app
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_a_killed_job_loses_only_itself(tmp_path):
    sweep = tmp_path / "sweep"
    # job #0 iterates long (tol 0); it is SIGKILLed while job #1 runs beside it and #2 waits
    args = [f"hydra.sweep.dir={sweep}", "hydra/launcher=local_processes", *TINY,
            "solver.tol=0", "solver.max_iter=3000,4,5"]
    cmd, env = app_command("burgers_closed_loop", *args, multirun=True)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    victim = job_process(proc, "max_iter=3000")
    assert victim is not None, "job #0 never started"
    time.sleep(0.5)
    os.kill(victim, signal.SIGKILL)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode != 0 and "killed by SIGKILL" in out, out[-3000:]
    assert "3 jobs: 2 completed, 1 failed (#0)" in out
    done = {p.parent.name: json.loads(p.read_text()) for p in sweep.glob("*/results.json")}
    assert len(done) == 2 and all(r["bt"]["fom_cost"] > 0 for r in done.values())
    assert not any("max_iter=3000" in name for name in done)
    summary = summarize_sweep(sweep, "--x", "solver.max_iter")
    assert "3 jobs: 2 ok, 0 failed, 1 missing." in summary.stdout


@pytest.mark.app
def test_resume_skips_the_finished_jobs(tmp_path):
    sweep = tmp_path / "sweep"
    args = [f"hydra.sweep.dir={sweep}", *TINY, "solver.max_iter=4,5"]
    run_app("burgers_closed_loop", *args, multirun=True)
    jobs = sorted(sweep.glob("*/results.json"))
    assert len(jobs) == 2
    kept, lost = jobs
    marked = {**json.loads(kept.read_text()), "marker": "from the first run"}
    kept.write_text(json.dumps(marked))
    lost.unlink()  # as if its job had been killed
    proc = run_app("burgers_closed_loop", *args, "resume=true", multirun=True)
    assert json.loads(kept.read_text()) == marked  # skipped: not rerun, not rewritten
    assert json.loads(lost.read_text())["bt"]["fom_cost"] > 0  # rerun in its old folder
    assert "finished before; skipped" in proc.stdout + proc.stderr
    assert len(list(sweep.glob("*/results.json"))) == 2


def test_phases_and_iteration_lines_log_progress(caplog):
    import logging

    import torch

    from torch_ilqr.experiment.progress import FanOut, IterationLines, Phases

    caplog.set_level(logging.INFO, logger="torch_ilqr.experiments")
    phases, lines = Phases(), IterationLines("rom", every_s=3600.0)
    seen = []

    class Recorder:
        def on_iteration(self, it, cost, info):
            seen.append(it)

        def on_finish(self, result):
            seen.append("end")

    logger = FanOut(None, lines, Recorder())
    with phases("solve"):
        for it in range(5):
            logger.on_iteration(it, torch.tensor([3.0 - it, 9.0]), {"active": 2})
        logger.on_finish(type("R", (), {"iterations": torch.tensor(4),
                                        "cost": torch.tensor([-1.0, 9.0])})())
    text = caplog.text
    assert "phase solve: started" in text and "phase solve: done in" in text
    assert list(phases.seconds) == ["solve"] and phases.seconds["solve"] >= 0
    assert text.count("rom: iteration") == 1  # the first; then one per hour
    assert "rom: iteration 0, best cost 3, 2 of 2 members active" in text
    assert "rom: finished after 4 iterations, best cost -1" in text
    assert seen == [0, 1, 2, 3, 4, "end"]


@pytest.mark.app
def test_the_fom_baseline_is_computed_once_per_setting(tmp_path, caplog, monkeypatch):
    import logging

    from tests.experiment.helpers import run_in_process

    caplog.set_level(logging.INFO, logger="torch_ilqr.experiments")
    monkeypatch.setenv("TORCH_ILQR_CACHE", str(tmp_path / "cache"))
    base = [o for o in TINY if not o.startswith("closed_loop.fom_baseline")]
    base += ["closed_loop.fom_max_iter=3", "solver.max_iter=5"]
    first = run_in_process("burgers_closed_loop", tmp_path / "a", *base, "rom.order=2")
    second = run_in_process("burgers_closed_loop", tmp_path / "b", *base, "rom.order=3")
    assert caplog.text.count("fom_ilqr: written to the cache") == 1
    assert caplog.text.count("fom_ilqr: read from the cache") == 1
    assert second["fom_ilqr"] == first["fom_ilqr"]
    other = run_in_process("burgers_closed_loop", tmp_path / "c", *base, "rom.order=3",
                           "closed_loop.fom_max_iter=2")  # another setting: computed anew
    assert other["fom_ilqr"]["iterations"] == 2
    assert caplog.text.count("fom_ilqr: written to the cache") == 2
    assert len(list((tmp_path / "cache").glob("fom_ilqr-*.pt"))) == 2
    uncached = run_in_process("burgers_closed_loop", tmp_path / "d", *base,
                              "closed_loop.fom_cache=false")
    assert uncached["fom_ilqr"]["cost"] == pytest.approx(first["fom_ilqr"]["cost"], rel=1e-12)
    assert caplog.text.count("from the cache") == 1


def test_a_bad_solver_option_fails_before_the_reductions(tmp_path, monkeypatch):
    import torch_ilqr as ti
    from tests.experiment.helpers import run_in_process

    calls = []
    monkeypatch.setattr(ti.problems, "balance", lambda *a, **k: calls.append(a))
    with pytest.raises(ValueError, match="tol"):
        run_in_process("burgers", tmp_path, *TINY, "solver.tol=-1")
    assert calls == []


def test_non_finite_values_stay_out_of_tensorboard_scalars(tmp_path):
    from omegaconf import OmegaConf

    from torch_ilqr.experiment.outputs import Outputs

    cfg = OmegaConf.create({"logger": {"tensorboard": False, "figures": False}})
    out = Outputs(cfg, tmp_path)
    written = []
    out.writer = type("W", (), {"add_scalar": lambda self, *a: written.append(a)})()
    for value in (1.5, float("inf"), float("nan"), -float("inf")):
        out.scalar("open_loop/bt_error", value, 3)
    assert written == [("open_loop/bt_error", 1.5, 3)]


SLURM = REPO / "conf" / "hydra" / "launcher" / "slurm.yaml"


def _slurm_settings_for_submitit_local() -> list[str]:
    """conf/hydra/launcher/slurm.yaml as hydra.launcher overrides of submitit's local executor:
    its resource keys (timeout, cpus, memory, nodes, tasks) carried over; the keys only sbatch
    reads (array_parallelism, setup) must be the SLURM launcher's own fields."""
    from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf

    settings = {k: v for k, v in yaml.safe_load(SLURM.read_text()).items() if k != "defaults"}
    local = set(LocalQueueConf.__dataclass_fields__)
    slurm_only = set(settings) - local
    assert slurm_only <= set(SlurmQueueConf.__dataclass_fields__), slurm_only
    assert {"timeout_min", "cpus_per_task", "mem_gb"} <= set(settings) & local
    return [f"hydra.launcher.{k}={v}" for k, v in settings.items() if k in local]


def test_the_slurm_launcher_config_composes():
    from tests.experiment.helpers import compose_app

    cfg = compose_app("burgers_closed_loop", ["hydra/launcher=slurm"], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    for key, value in yaml.safe_load(SLURM.read_text()).items():
        if key != "defaults":
            assert launcher[key] == value, key


@pytest.mark.app
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_slurm_settings_through_submitit_local_kill_resume_summarize(tmp_path):
    """What a SLURM sweep does, on this machine (submitit runs each job in its own process as
    sbatch would).  Unlike local_processes, a killed job fails the whole sweep command (submitit
    raises while collecting its result), though the other job's results stay; resume=true then
    reruns only the killed job, and summarize counts both states."""
    sweep = tmp_path / "sweep"
    args = [f"hydra.sweep.dir={sweep}", "hydra/launcher=submitit_local",
            *_slurm_settings_for_submitit_local(), *TINY, "solver.max_iter=4,5"]
    cmd, env = app_command("burgers_closed_loop", *args, multirun=True)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    victim = job_process(proc, "max_iter=4")
    assert victim is not None, "job #0 never started"
    os.kill(victim, signal.SIGSTOP)  # held until job #1 is done: then killed, whatever the timing
    deadline = time.monotonic() + 300
    while not list(sweep.glob("*max_iter=5*/results.json")) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.kill(victim, signal.SIGKILL)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode != 0 and "has not produced any output" in out, out[-3000:]
    done = list(sweep.glob("*/results.json"))
    assert len(done) == 1 and "max_iter=5" in done[0].parent.name
    assert "2 jobs: 1 ok, 0 failed, 1 missing." in summarize_sweep(sweep).stdout
    kept = done[0]
    marked = {**json.loads(kept.read_text()), "marker": "from the first run"}
    kept.write_text(json.dumps(marked))
    run_app("burgers_closed_loop", *args, "resume=true", multirun=True)
    assert json.loads(kept.read_text()) == marked  # skipped: not rerun, not rewritten
    rerun = [p for p in sweep.glob("*/results.json") if p != kept]
    assert len(rerun) == 1 and json.loads(rerun[0].read_text())["bt"]["fom_cost"] > 0
    assert "2 jobs: 2 ok, 0 failed, 0 missing." in summarize_sweep(sweep).stdout
