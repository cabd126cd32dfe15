"""Threads per job (torch_ilqr.experiment.threads) and the time-parallel solver option."""

import pytest
import torch

from tests.experiment.helpers import compose_app
from torch_ilqr.experiment.builders import make_solver
from torch_ilqr.experiment.threads import DEFAULT_THREADS, apply_threads


def test_apply_threads_sets_or_keeps_the_count():
    before = torch.get_num_threads()
    try:
        assert apply_threads(0) == before
        assert apply_threads(1) == 1 == torch.get_num_threads()
        with pytest.raises(ValueError, match="threads must be >= 0"):
            apply_threads(-1)
    finally:
        torch.set_num_threads(before)


def test_apply_threads_limits_numpy_and_scipy_blas_too():
    import scipy.linalg  # noqa: F401 - loads SciPy's own OpenBLAS (the compiled kernels' BLAS)
    from threadpoolctl import threadpool_info, threadpool_limits

    before, torch_before = threadpool_info(), torch.get_num_threads()
    try:
        threadpool_limits(limits=2)  # as without OMP_NUM_THREADS on 2 cores
        apply_threads(1)
        blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
        assert blas and all(i["num_threads"] == 1 for i in blas)
    finally:
        torch.set_num_threads(torch_before)
        threadpool_limits(limits=max(i["num_threads"] for i in before))


def test_jobs_default_to_one_thread_and_the_solver_group_has_time_parallel():
    cfg = compose_app("pendulum")
    assert cfg.threads == DEFAULT_THREADS == 1
    assert compose_app("pendulum", ["threads=0"]).threads == 0
    cfg = compose_app("pendulum", ["solver=time_parallel"])
    import torch_ilqr as ti

    problem = ti.problems.pendulum(horizon=10)
    assert make_solver(problem, cfg.solver).time_parallel is not None
    assert make_solver(problem, compose_app("pendulum").solver).time_parallel is None
