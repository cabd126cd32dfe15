"""Modules that moved into subpackages stay importable under their old flat names
(``torch_ilqr.lqr`` is ``torch_ilqr.lq.riccati``, the same module object)."""

from __future__ import annotations

import importlib
import sys

MOVED = {  # old module under torch_ilqr -> where it lives now
    "lqr": "lq.riccati",
    "parallel_lqr": "lq.parallel",
    "compiled_lq": "lq.compiled",
    "_adjoint": "lq.adjoint",
    "box_qp": "lq.box_qp",
    "parallel_box": "lq.parallel_box",
    "scan": "lq.scan",
    "solver": "solvers.ilqr",
    "time_parallel": "solvers.time_parallel",
    "constrained": "solvers.constrained",
    "implicit": "solvers.implicit",
    "result": "solvers.result",
    "bounds": "solvers.bounds",
    "_iterations": "solvers.iterations",
    "jacobians": "_internal.jacobians",
    "cost": "costs.quadratic",
    "autodiff_cost": "costs.autodiff",
    "rollout": "control.rollout",
    "mpc": "control.mpc",
    "coarse_to_fine": "control.coarse_to_fine",
    "multistart": "control.multistart",
    "disturbances": "control.disturbances",
    "_linalg": "_internal.linalg",
    "_numba": "_internal.numba",
    "_sparse": "_internal.sparse",
    "_validation": "_internal.validation",
    "systems.toys": "dynamics.toys",
}


def keep_old_module_paths(package) -> None:
    """Register each moved module under its old name in ``sys.modules`` and, where the name
    is free, as an attribute of ``package`` (``ti.lqr`` stays the function)."""
    for old, new in MOVED.items():
        module = importlib.import_module(f"{package.__name__}.{new}")
        sys.modules.setdefault(f"{package.__name__}.{old}", module)
        if "." not in old and not hasattr(package, old):
            setattr(package, old, module)
