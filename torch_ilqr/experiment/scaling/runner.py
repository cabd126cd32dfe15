"""The subprocess runner of the scaling study: one measured path in a fresh process, with its
thread count fixed in the environment, stopped after ``scaling.time_limit_s``, capped at
``scaling.memory_limit_gb`` of address space, its peak RSS read from ``os.wait4``."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

import torch_ilqr
from torch_ilqr.experiment.scaling.measure import KINDS

CHILD = "torch_ilqr.experiment.scaling.measure"

def thread_environment(threads: int) -> dict[str, str]:
    """The environment of a measurement process: BLAS/OpenMP pools of ``threads`` (> 0)."""
    env = dict(os.environ)
    repo = str(Path(torch_ilqr.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (repo, env.get("PYTHONPATH")) if p)
    if threads > 0:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env[var] = str(threads)
    return env


OOM_MESSAGES = ("can't allocate memory", "Unable to allocate", "MemoryError", "std::bad_alloc",
                "out of memory")


def memory_limit_bytes(limit_gb: float) -> int:
    """The address-space cap of a measurement process: ``limit_gb``, or with 0, the memory
    available now less 1 GB (so that on a shared machine an allocation fails inside the
    process instead of waking the kernel's OOM killer)."""
    if limit_gb > 0:
        return int(limit_gb * 1e9)
    available = None
    if os.path.exists("/proc/meminfo"):
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
    if available is None:
        return resource.RLIM_INFINITY
    return max(available - 10**9, 10**9)


def run_path(kind: str, cfg: DictConfig, job_dir: Path) -> dict:
    """Measure path ``kind`` of the point ``cfg`` in a fresh process; its record.

    The record is the child's last snapshot plus ``status`` (ok; timeout; out_of_memory: an
    allocation beyond ``scaling.memory_limit_gb`` failed; killed: a signal; failed: another
    error, see ``error`` and ``log``), ``wall_s`` (process start to end), ``cpu_s`` (its user +
    system CPU time), ``peak_rss_gb`` (the whole process's, from ``wait4``), ``memory_limit_gb``
    and the load average before and after.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    job_dir = Path(job_dir)
    spec, snap_path = job_dir / f"path_{kind}.spec.json", job_dir / f"path_{kind}.json"
    log_path = job_dir / f"path_{kind}.log"
    spec.write_text(json.dumps({"kind": kind, "cfg": OmegaConf.to_container(cfg, resolve=True)}))
    snap_path.unlink(missing_ok=True)
    limit = float(cfg.scaling.time_limit_s)
    mem_limit = memory_limit_bytes(float(cfg.scaling.memory_limit_gb))

    def cap_memory():  # runs in the child, before it executes Python
        resource.setrlimit(resource.RLIMIT_AS, (mem_limit, mem_limit))

    load_before = os.getloadavg()
    start = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", CHILD, str(spec), str(snap_path)],
                                env=thread_environment(int(cfg.threads)), stdout=log,
                                stderr=subprocess.STDOUT, preexec_fn=cap_memory)
        stopped = threading.Event()

        def stop():
            stopped.set()
            proc.kill()

        timer = threading.Timer(limit, stop)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
    record = json.loads(snap_path.read_text()) if snap_path.exists() else {"kind": kind}
    code = proc.returncode
    tail = log_path.read_text()[-2000:]
    status = ("timeout" if stopped.is_set() else "ok" if code == 0 and record.get("finished")
              else "killed" if code < 0 else "failed")
    if status == "failed" and any(m in tail for m in OOM_MESSAGES):
        status = "out_of_memory"
    record.update(
        status=status, exit_code=code, wall_s=time.perf_counter() - start, time_limit_s=limit,
        cpu_s=usage.ru_utime + usage.ru_stime, peak_rss_gb=usage.ru_maxrss * 1024 / 1e9,
        memory_limit_gb=None if mem_limit == resource.RLIM_INFINITY else mem_limit / 1e9,
        load_before=load_before, load_after=os.getloadavg(), log=log_path.name,
    )
    if status in ("failed", "out_of_memory"):
        record["error"] = tail
    return record
