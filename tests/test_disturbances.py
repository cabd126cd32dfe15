"""smooth_periodic_fields: periodic, of the requested RMS, seeded."""

import math

import pytest
import torch

from torch_ilqr.control.disturbances import smooth_periodic_fields


def test_fields_are_periodic_smooth_and_of_the_requested_rms():
    nodes = torch.arange(200, dtype=torch.float64) / 200
    g = torch.Generator().manual_seed(0)
    F = smooth_periodic_fields(nodes, 4000, 0.05, 3, g)
    assert F.shape == (4000, 200)
    # the mean square over nodes and draws is scale² (each mode carries scale²/modes/2 · 2)
    assert math.isclose(float(F.pow(2).mean().sqrt()), 0.05, rel_tol=0.03)
    # periodic: the field at ξ = 1 (evaluated directly) equals the one at ξ = 0
    g = torch.Generator().manual_seed(1)
    ends = smooth_periodic_fields(torch.tensor([0.0, 1.0], dtype=torch.float64), 5, 0.1, 2, g)
    torch.testing.assert_close(ends[:, 0], ends[:, 1], rtol=0, atol=1e-14)
    a = smooth_periodic_fields(nodes, 2, 0.1, 3, torch.Generator().manual_seed(7))
    b = smooth_periodic_fields(nodes, 2, 0.1, 3, torch.Generator().manual_seed(7))
    assert torch.equal(a, b)


@pytest.mark.parametrize("kwargs,match", [({"count": 0}, "count"), ({"modes": 0}, "modes"),
                                          ({"scale": -1.0}, "scale")])
def test_bad_arguments_name_themselves(kwargs, match):
    args = {"count": 2, "scale": 0.1, "modes": 2} | kwargs
    with pytest.raises(ValueError, match=match):
        smooth_periodic_fields(torch.linspace(0, 1, 5), **args)
