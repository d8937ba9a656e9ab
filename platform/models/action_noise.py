"""Temporally correlated exploration noise for acting in the env: Gaussian noise with a 1/f^beta power spectrum.

Not in the DayDreaming paper; an opt-in (``LoopConfig.action_noise_beta > 0``) for the failure that
studies/learning measured on Reach: the actor's std sits at its floor, its white per-step noise averages out within
a few control steps, and a run whose hand stops a few centimetres from the goal never collects frames nearer. With
colored noise (Eberhard et al. 2023, "Pink Noise Is All You Need: Colored Noise Exploration in Deep Reinforcement
Learning") the same per-step std drifts for many steps in one direction, so the hand wanders further around where
the policy takes it. beta = 0 is white noise (the actor's own samples), 1 pink, 2 red (Brownian-like).

The training loop draws one sequence per episode and action dimension (:func:`colored_noise`) and hands step t's
draw to the agent as the standard-normal part of its exploration sample (``Agent.act(..., noise=...)``): the
marginal distribution of every action is the agent's own; only its correlation across steps changes.
"""

from __future__ import annotations

import math

import torch


def check_beta(beta: float, name: str) -> None:
    """One-line ValueError unless ``beta`` (called ``name`` in the message) is a finite number >= 0."""
    if not (isinstance(beta, (int, float)) and not isinstance(beta, bool) and math.isfinite(beta) and beta >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0 (0 white, 1 pink, 2 red), got {beta!r}")


def colored_noise(beta: float, steps: int, dims: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Gaussian noise (steps, dims) with power spectral density proportional to 1/f^beta along the steps, each
    entry of unit variance (in expectation over draws), the dims independent.

    Spectral synthesis (Timmer & Koenig 1995): complex Gaussian amplitudes scaled by f^(-beta/2), with frequencies
    below 1/steps raised to 1/steps (so the zero-frequency term stays finite), transformed back by an inverse real
    FFT, and divided by the std those amplitudes imply. Draws come from ``generator`` (torch's global generator
    when None, so a run's checkpointed RNG state covers them).
    """
    check_beta(beta, "colored_noise: beta")
    if steps < 1 or dims < 1:
        raise ValueError(f"colored_noise: steps and dims must be >= 1, got {steps=}, {dims=}")
    freqs = torch.fft.rfftfreq(steps, dtype=torch.float64).clamp_min(1.0 / steps)  # (F,) cycles per step
    scale = freqs.pow(-beta / 2.0)  # amplitude: power ~ f^-beta
    real = torch.randn(dims, freqs.numel(), generator=generator, dtype=torch.float64) * scale
    imag = torch.randn(dims, freqs.numel(), generator=generator, dtype=torch.float64) * scale
    imag[:, 0] = 0.0  # the zero-frequency term of a real signal is real
    nyquist = steps % 2 == 0
    if nyquist:
        imag[:, -1] = 0.0  # so is the Nyquist term of an even-length one
    # Var of each output sample: (s_0^2 + 4 sum_mid s_k^2 + [s_N^2 if even]) / steps^2, the mid terms counting the
    # Hermitian pair k, steps - k (2 Re(X_k e^{i theta}) has variance 4 s_k^2).
    sq = scale.square()
    mid = sq[1:-1] if nyquist else sq[1:]
    var = (sq[0] + 4.0 * mid.sum() + (sq[-1] if nyquist else 0.0)) / steps**2
    signal = torch.fft.irfft(torch.complex(real, imag), n=steps, dim=-1)  # (dims, steps)
    return (signal / var.sqrt()).T.to(torch.float32).contiguous()


class EpisodeNoise:
    """Step-by-step draws of :func:`colored_noise` for one env stream: a fresh (horizon, dims) sequence at each
    episode start (and, should an episode outlast it, every ``horizon`` steps after)."""

    def __init__(self, beta: float, horizon: int, dims: int):
        if horizon < 1:
            raise ValueError(f"EpisodeNoise: horizon must be >= 1 step, got {horizon=}")
        check_beta(beta, "EpisodeNoise: beta")
        self.beta, self.horizon, self.dims = beta, horizon, dims
        self._sequence: torch.Tensor | None = None
        self._t = 0

    def next(self, is_first: bool) -> torch.Tensor:
        """The standard-normal draw (dims,) for this step; ``is_first`` starts a new episode's sequence."""
        if is_first or self._sequence is None or self._t == self.horizon:
            self._sequence, self._t = colored_noise(self.beta, self.horizon, self.dims), 0
        draw = self._sequence[self._t]
        self._t += 1
        return draw
