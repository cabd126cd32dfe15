"""ViscosityBatch: member b is the Burgers model at viscosity factor_b · ε."""

import pytest
import torch

import torch_ilqr as ti


def test_viscosity_batch_is_the_fom_at_each_members_viscosity():
    fom = ti.systems.Burgers(n=12, m=3, viscosity=5e-4)
    plant = ti.systems.ViscosityBatch(fom, torch.tensor([1.0, 4.0]))
    g = torch.Generator().manual_seed(0)
    x, u = torch.randn(2, 12, generator=g), torch.randn(2, 3, generator=g)
    for b, eps in enumerate((5e-4, 2e-3)):
        ref = ti.systems.Burgers(n=12, m=3, viscosity=eps)
        torch.testing.assert_close(plant(x, u)[b], ref(x[b], u[b]), rtol=1e-13, atol=1e-15)
        fx, fu = plant.jacobians(x, u)
        rx, ru = ref.jacobians(x[b], u[b])
        torch.testing.assert_close(fx[b], rx, rtol=1e-13, atol=1e-15)
        torch.testing.assert_close(fu[b], ru, rtol=0, atol=0)
    assert plant.select(torch.tensor([1])).factors.tolist() == [4.0]


def test_viscosity_batch_rejects_bad_factors_and_batches():
    fom = ti.systems.Burgers(n=12, m=3, viscosity=5e-4)
    with pytest.raises(ValueError, match="factors must be"):
        ti.systems.ViscosityBatch(fom, torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="factors must be"):
        ti.systems.ViscosityBatch(fom, [1.0, 2.0])
    plant = ti.systems.viscosity.viscosity_batch(fom, [1.0, 2.0])
    with pytest.raises(ValueError, match="2 members"):
        plant(torch.zeros(3, 12), torch.zeros(3, 3))
