"""Flow-matching math: interpolant, target, shifted times, weighting, Euler sampler."""

import torch

from wamkit.core.flow import FlowMatching, masked_mean, shift_sigma


def test_interpolant_and_target():
    fm = FlowMatching()
    x0, eps = torch.randn(3, 5), torch.randn(3, 5)
    assert torch.allclose(fm.add_noise(x0, eps, torch.zeros(3)), x0)
    assert torch.allclose(fm.add_noise(x0, eps, torch.ones(3)), eps)
    s = torch.tensor([0.25, 0.5, 0.75])
    assert torch.allclose(fm.add_noise(x0, eps, s), (1 - s[:, None]) * x0 + s[:, None] * eps)
    assert torch.equal(fm.velocity(x0, eps), eps - x0)


def test_shift_pushes_toward_noise():
    u = torch.tensor([0.0, 0.2, 0.5, 1.0], dtype=torch.float64)
    s = shift_sigma(u, 5.0)
    assert s[0] == 0 and s[-1] == 1
    assert torch.isclose(s[2], torch.tensor(5 * 0.5 / (1 + 4 * 0.5), dtype=torch.float64))
    assert (s[1:-1] > u[1:-1]).all()
    sig = FlowMatching().sample_sigma(20000, torch.Generator().manual_seed(0))
    assert 0.7 < float(sig.median()) < 0.9  # median φ(0.5) = 5/6


def test_weight_is_a_bell_with_mean_one_on_the_training_grid():
    fm = FlowMatching()
    u = torch.linspace(1.0, 0.0, 1001, dtype=torch.float64)[:-1]
    w = fm.weight(shift_sigma(u, 5.0))
    assert abs(float(w.double().mean()) - 1.0) < 1e-6
    assert float(fm.weight(torch.tensor([0.5]))) > float(fm.weight(torch.tensor([0.9])))
    assert float(fm.weight(torch.tensor([1.0]))) < 1e-3


def test_euler_recovers_x0_on_a_straight_path():
    fm = FlowMatching()
    x0, eps = torch.randn(4, 6), torch.randn(4, 6)
    seen = []

    def v(x, t):
        seen.append(t.clone())
        return eps - x0  # the exact velocity of the linear interpolant

    out = fm.sample(v, eps, steps=10)
    assert torch.allclose(out, x0, atol=1e-5)
    assert len(seen) == 10 and float(seen[0][0]) == 1000.0
    grid = fm.sigmas(10)
    assert grid[0] == 1 and grid[-1] == 0 and (grid[1:] < grid[:-1]).all()


def test_masked_mean():
    v = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    m = torch.tensor([[True, False, True], [False, False, False]])
    assert torch.equal(masked_mean(v, m, 1), torch.tensor([2.0, 0.0]))


def test_sample_noise_is_independent_of_batch_split():
    from wamkit.core.flow import SampleNoise

    whole = SampleNoise([10, 11, 12, 13])
    a, b = SampleNoise([10, 11]), SampleNoise([12, 13])
    assert torch.equal(whole.randn((3,)), torch.cat([a.randn((3,)), b.randn((3,))]))
    fm = FlowMatching()
    assert torch.equal(fm.sample_sigma(4, SampleNoise([1, 2, 3, 4]))[2:], fm.sample_sigma(2, SampleNoise([3, 4])))
