"""A local Hydra launcher that survives a killed job: ``hydra/launcher=isolated``.

Every job runs in a fresh child process (forked from the launcher, so that nothing is pickled
and no worker is reused), at most ``n_jobs`` at a time.  A job that raises, or whose process
dies (SIGKILL, SIGTERM, the out-of-memory killer), is reported as failed; the other jobs run
on and keep their results.  Hydra exits non-zero at the end when any job failed.

Linux and macOS only (``fork``).  Imports neither torch nor torch_ilqr.
"""

import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.utils import (
    JobReturn,
    JobStatus,
    configure_log,
    filter_overrides,
    run_job,
    setup_globals,
)
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

log = logging.getLogger(__name__)


@dataclass
class IsolatedLauncherConf:
    _target_: str = "hydra_plugins.torch_ilqr_launcher.isolated_launcher.IsolatedLauncher"
    n_jobs: int = 2              # jobs running at once; <= 0: one per CPU
    grace_s: float = 10.0        # on Ctrl-C/SIGTERM of the launcher: SIGTERM, then SIGKILL


ConfigStore.instance().store(group="hydra/launcher", name="isolated", node=IsolatedLauncherConf,
                             provider="torch_ilqr")


class JobDied(RuntimeError):
    """A job's process ended without reporting (killed by a signal, or exited abruptly)."""


def describe_exit(code: int) -> str:
    """'killed by SIGKILL (signal 9; also what the out-of-memory killer sends)' or 'exit 3'."""
    if code >= 0:
        return f"exited with code {code}"
    name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else "?"
    oom = "; also what the out-of-memory killer sends" if -code == signal.SIGKILL else ""
    return f"killed by {name} (signal {-code}{oom})"


def _raise_exit(signum, frame):
    raise SystemExit(128 + signum)


def _exit_on_sigterm():
    """SIGTERM to the launcher becomes SystemExit, so that it stops its jobs first; the old
    handler (None off the main thread, where none can be set)."""
    try:
        return signal.signal(signal.SIGTERM, _raise_exit)
    except ValueError:
        return None


def _child(launcher: "IsolatedLauncher", sweep_config: DictConfig, conn) -> None:
    """Run one job in this (forked) process; send (ok, error text) and leave at once."""
    code = 0
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the launcher's handler
    try:
        ret = run_job(hydra_context=launcher.hydra_context, task_function=launcher.task_function,
                      config=sweep_config, job_dir_key="hydra.sweep.dir",
                      job_subdir_key="hydra.sweep.subdir")
        if ret.status == JobStatus.COMPLETED:
            conn.send((True, ""))
        else:
            exc = ret._return_value
            text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            sys.stderr.write(text)
            conn.send((False, f"{type(exc).__name__}: {exc}"[:20000]))
    except BaseException as exc:  # noqa: BLE001 - report anything, then leave
        traceback.print_exc()
        conn.send((False, f"{type(exc).__name__}: {exc}"[:20000]))
        code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


class IsolatedLauncher(Launcher):
    def __init__(self, n_jobs: int = 2, grace_s: float = 10.0) -> None:
        self.n_jobs = n_jobs if n_jobs > 0 else (os.cpu_count() or 1)
        self.grace_s = float(grace_s)
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction,
              config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        log.info("Launching %d jobs, each in its own process, %d at a time", len(job_overrides),
                 self.n_jobs)
        ctx = multiprocessing.get_context("fork")
        pending = list(enumerate(job_overrides, start=initial_job_idx))
        running: dict = {}  # sentinel -> (idx, overrides, process, connection)
        returns: dict[int, JobReturn] = {}
        old_handler = _exit_on_sigterm()
        try:
            while pending or running:
                while pending and len(running) < self.n_jobs:
                    idx, overrides = pending.pop(0)
                    log.info("\t#%d : %s", idx, " ".join(filter_overrides(overrides)))
                    sweep_config = self.hydra_context.config_loader.load_sweep_config(
                        self.config, list(overrides))
                    with open_dict(sweep_config):
                        sweep_config.hydra.job.id = idx
                        sweep_config.hydra.job.num = idx
                    recv, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_child, args=(self, sweep_config, send))
                    proc.start()
                    send.close()
                    running[proc.sentinel] = (idx, list(overrides), proc, recv)
                for sentinel in multiprocessing.connection.wait(list(running)):
                    idx, overrides, proc, recv = running.pop(sentinel)
                    returns[idx] = self._collect(idx, overrides, proc, recv)
        finally:
            self._stop(running)
            if old_handler is not None:
                signal.signal(signal.SIGTERM, old_handler)
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        bad = [i for i, r in returns.items() if r.status != JobStatus.COMPLETED]
        log.info("%d jobs: %d completed, %d failed%s", len(returns), len(returns) - len(bad),
                 len(bad), f" (#{', #'.join(map(str, sorted(bad)))})" if bad else "")
        return [returns[i] for i in sorted(returns)]

    def _collect(self, idx: int, overrides: list, proc, recv) -> JobReturn:
        try:
            report = recv.recv() if recv.poll() else None
        except EOFError:  # it died without a word
            report = None
        recv.close()
        proc.join()
        ret = JobReturn(overrides=overrides, status=JobStatus.COMPLETED)
        if report is not None and report[0]:
            return ret
        ret.status = JobStatus.FAILED
        if report is not None:
            ret.return_value = RuntimeError(f"job #{idx} failed: {report[1]}")
        else:
            ret.return_value = JobDied(f"job #{idx} ({' '.join(overrides)}) "
                                       f"{describe_exit(proc.exitcode)}; the other jobs ran on")
        log.error("%s", ret._return_value)
        return ret

    def _stop(self, running: dict) -> None:
        """SIGTERM every job still running (the launcher itself was interrupted), then KILL."""
        procs = [entry[2] for entry in running.values()]
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(self.grace_s)
            if proc.is_alive():
                proc.kill()
                proc.join()
