"""Fast paths are methods and flags declared on the base classes (ControlSystem,
DiscreteDynamics) and called directly: an override gets its fast path, the base its default,
and a near-miss spelling of a capability warns at class definition."""

import pathlib
import re

import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.systems.base import CAPABILITIES, ControlSystem


class _Linear(ControlSystem):
    def __init__(self):
        super().__init__(2, 1)

    def forward(self, x, u):
        return torch.stack([x[..., 1], -x[..., 0] + u[..., 0]], -1)


def test_the_base_classes_declare_every_capability_with_its_default():
    s, x, u = _Linear(), torch.zeros(2), torch.zeros(1)
    assert s.descriptor_form() is None and s.sparse_jacobians(x, u) is None
    assert s.analytic_jacobians is False and s.quadratic_vector_field is False
    assert s.select(torch.tensor([0])) is s
    dyn = ti.DiscreteDynamics(lambda x, u: x, state_dim=2, control_dim=1)
    assert dyn.accepts_history is False and dyn.sparse_linearize(x, u) is None


def test_an_override_gets_its_fast_path():
    calls = []

    class Sparse(_Linear):
        def sparse_jacobians(self, x, u):
            calls.append(x.shape)
            return None

    dyn = ti.discretize(Sparse(), 0.1, "euler")
    assert dyn.sparse_linearize(torch.zeros(1, 4, 2), torch.zeros(1, 3, 1)) is None
    assert calls == [(1, 3, 2)]
    assert ti.discretize(ti.systems.Burgers(n=11, sparse=True), 0.01, "backward_euler"
                         ).accepts_history


@pytest.mark.parametrize("typo", ["sparse_jacobian", "descriptor_from", "analytical_jacobians",
                                  "quadratic_vectorfield"])
def test_a_misspelled_capability_warns(typo):
    with pytest.warns(UserWarning, match=rf"{typo} is not a ControlSystem capability; did you "
                                         r"mean"):
        type("Typo", (_Linear,), {typo: lambda self, *a: None})


def test_ordinary_names_do_not_warn(recwarn):
    type("Fine", (_Linear,), {"jacobians": ControlSystem.jacobians, "selection": 1, "mass": 2})
    assert not [w for w in recwarn if "capability" in str(w.message)]


def test_a_system_that_is_no_control_system_is_refused():
    module = torch.nn.Linear(2, 2)
    module.state_dim, module.control_dim = 2, 1
    with pytest.raises(ValueError, match="system must be a torch_ilqr.systems.ControlSystem"):
        ti.discretize(module, 0.1)


def test_no_capability_is_looked_up_by_name():
    root = pathlib.Path(ti.__file__).parent
    names = "|".join(CAPABILITIES + ("accepts_history", "running_params", "terminal_params",
                                      "quadratize"))
    pattern = re.compile(rf"""(getattr|hasattr)\([^)]*["']({names})["']""")
    library = [f for f in root.rglob("*.py") if "experiment" not in f.relative_to(root).parts]
    found = [f"{f.relative_to(root)}: {m.group(0)}" for f in library
             for m in pattern.finditer(f.read_text())]
    assert not found, found
