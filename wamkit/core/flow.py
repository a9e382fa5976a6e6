"""Flow matching: interpolant, targets, shifted time sampling, loss weighting, Euler grid.

Convention: σ ∈ [0, 1], σ = 1 is pure noise; the network sees t = 1000·σ.

* interpolant ``x_σ = (1 − σ)·x0 + σ·ε``, target velocity ``v = ε − x0``;
* shifted times ``σ = φ(u) = s·u / (1 + (s − 1)·u)``, ``u ~ U(0, 1)``, shift s = 5;
* per-sample weight: a bell ``y(t) = exp(−2((t − 500)/1000)²)`` shifted to 0 at its
  minimum over the shifted 1000-point training grid and normalised to mean 1 on it;
* sampler: Euler on ``u = linspace(1, 0, N + 1)`` mapped through φ.
"""

from __future__ import annotations

import torch

NUM_TRAIN_TIMESTEPS = 1000


def shift_sigma(u: torch.Tensor, shift: float) -> torch.Tensor:
    """φ(u) = s·u / (1 + (s − 1)·u)."""
    if shift <= 0:
        raise ValueError(f"shift must be positive, got {shift}")
    return shift * u / (1.0 + (shift - 1.0) * u)


class FlowMatching:
    """Rectified-flow training and sampling schedule (one instance per modality)."""

    def __init__(self, shift: float = 5.0, num_train_timesteps: int = NUM_TRAIN_TIMESTEPS) -> None:
        self.shift = float(shift)
        self.T = int(num_train_timesteps)
        self._grids: dict[int, tuple[float, ...]] = {}  # steps -> sigmas(steps) as plain floats
        u = torch.linspace(1.0, 0.0, self.T + 1, dtype=torch.float64, device="cpu")[:-1]
        y = self._bell(shift_sigma(u, self.shift) * self.T)
        self._y_min = float(y.min())
        self._y_mean = float((y - self._y_min).mean())

    def _bell(self, t: torch.Tensor) -> torch.Tensor:
        return torch.exp(-2.0 * ((t - self.T / 2) / self.T) ** 2)

    def sample_sigma(self, n: int, generator: "torch.Generator | SampleNoise | None" = None,
                     device: torch.device | str = "cpu") -> torch.Tensor:
        """``[n]`` training noise levels σ (float32)."""
        if isinstance(generator, SampleNoise):
            u = generator.rand()
        else:
            u = torch.rand(n, generator=generator, dtype=torch.float64, device="cpu")
        return shift_sigma(u, self.shift).to(device=device, dtype=torch.float32)

    def timestep(self, sigma: torch.Tensor) -> torch.Tensor:
        """Network time t = T·σ."""
        return sigma * self.T

    @staticmethod
    def _bcast(sigma: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return sigma.reshape(sigma.shape[0], *([1] * (x.ndim - 1))).to(x.dtype)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """``x_σ = (1 − σ)·x0 + σ·ε`` with σ ``[B]`` broadcast over the other dims."""
        s = self._bcast(sigma, x0)
        return (1 - s) * x0 + s * noise

    @staticmethod
    def velocity(x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Training target ``ε − x0``."""
        return noise - x0

    def velocity_from_x0(self, x_sigma: torch.Tensor, x0_hat: torch.Tensor, sigma: torch.Tensor,
                         sigma_min: float) -> torch.Tensor:
        """The velocity implied by a clean-sample prediction: ``v̂ = (x_σ − x̂0) / max(σ, σ_min)``.

        Exact for σ ≥ σ_min (``x_σ − x0 = σ·(ε − x0)``); the clamp bounds the ``1/σ`` gain
        near the data end of the path. Training clamps the target the same way
        (``FlowTarget.velocity_target``), as Li & He 2025 do (σ_min = 0.05)."""
        s = self._bcast(sigma.clamp_min(sigma_min), x_sigma)
        return (x_sigma - x0_hat) / s

    def weight(self, sigma: torch.Tensor) -> torch.Tensor:
        """Per-sample loss weight ``[B]`` (mean 1 under the shifted training distribution)."""
        y = self._bell(sigma.double() * self.T)  # on sigma's device
        return ((y - self._y_min) / (self._y_mean + 1e-10)).to(torch.float32)

    def sigmas(self, steps: int) -> torch.Tensor:
        """Inference grid ``[steps + 1]`` from σ = 1 down to σ = 0."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        u = torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64, device="cpu")
        return shift_sigma(u, self.shift).to(torch.float32)

    def sample(self, velocity_fn, noise: torch.Tensor, steps: int = 10) -> torch.Tensor:
        """Euler integration from ``noise`` (σ = 1) to σ = 0.

        ``velocity_fn(x, t)`` gets the current sample and the network time ``[B]``.
        """
        grid = self._grids.get(steps)
        if grid is None:  # plain floats, computed once (a compiled sampler reads them as constants)
            grid = self._grids[steps] = tuple(self.sigmas(steps).tolist())
        x = noise
        for i in range(steps):
            t = torch.full((x.shape[0],), grid[i] * self.T, device=x.device)
            x = x + velocity_fn(x, t) * (grid[i + 1] - grid[i])
        return x


class SampleNoise:
    """Per-sample random streams: sample ``i`` draws from its own generator seeded with
    ``seeds[i]``, so a sample's noise does not depend on how a batch is split across
    processes or micro-batches (data-parallel runs then match single-process runs)."""

    def __init__(self, seeds: list[int]) -> None:
        self.gens = [torch.Generator().manual_seed(int(s)) for s in seeds]

    @classmethod
    def of(cls, generators: list[torch.Generator]) -> "SampleNoise":
        """Streams that go on from existing generators (one per sample), e.g. one per evaluation
        episode across its re-plans."""
        out = cls([])
        out.gens = list(generators)
        return out

    def __len__(self) -> int:
        return len(self.gens)

    def randn(self, shape: tuple[int, ...]) -> torch.Tensor:
        """``[B, *shape]`` standard normal."""
        return torch.stack([torch.randn(shape, generator=g) for g in self.gens])

    def rand(self) -> torch.Tensor:
        """``[B]`` uniform in [0, 1)."""
        return torch.cat([torch.rand(1, generator=g, dtype=torch.float64) for g in self.gens])


def masked_mean(values: torch.Tensor, valid: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Mean of ``values`` over ``dim`` where ``valid``; 0 where nothing is valid."""
    valid = valid.to(values.dtype)
    return (values * valid).sum(dim) / valid.sum(dim).clamp_min(1.0)
