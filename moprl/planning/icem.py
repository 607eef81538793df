"""The iCEM parts of :class:`~moprl.planning.CEMPlanner`: coloured noise and the population schedule.

iCEM (Pinneri et al., CoRL 2020, "Sample-efficient Cross-Entropy Method for
Real-time Planning") reaches CEM's plans with far fewer samples through
temporally correlated ("coloured") sampling noise, elites kept across
iterations and steps, and a population that shrinks over the iterations.
This module holds the two pure functions the planner uses for the first and
the last; the planner itself does the carry-over.

Examples:
    >>> import torch
    >>> noise = coloured_noise((1000, 16), 2.0, generator=torch.Generator().manual_seed(0))
    >>> noise.shape, round(float(noise.var()), 1)
    (torch.Size([1000, 16]), 1.0)
    >>> population_schedule(200, 20, 5, decay=1.25, min_population=32)
    [(200, 20), (160, 16), (128, 13), (102, 10), (82, 8)]
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = ["check_icem_options", "check_record_sizes", "coloured_noise", "population_schedule", "round_half_up"]


def round_half_up(x: float) -> int:
    """``x`` rounded to the nearest int, halves up (python's ``round`` rounds halves to even).

    Examples:
        >>> round_half_up(2.5), round(2.5)
        (3, 2)
    """
    return int(math.floor(x + 0.5))


def _spectrum_scale(horizon: int, beta: float, device) -> torch.Tensor:
    """The amplitude ``f**(-beta/2)`` of each rfft frequency, normalised to unit variance per step."""
    freqs = torch.fft.rfftfreq(horizon, device=device, dtype=torch.float64)
    if horizon > 1:
        freqs[0] = freqs[1]  # the mean gets the lowest frequency's weight (no infinite power at f = 0)
    else:
        freqs[0] = 1.0
    scale = freqs ** (-beta / 2.0)
    # the variance of one step: each interior frequency (a conjugate pair) adds 4 s^2 / H^2,
    # the mean (and the Nyquist term of an even H), real only and sqrt(2)-scaled, add 2 s^2 / H^2
    weight = torch.full_like(scale, 4.0)
    weight[0] = 2.0
    if horizon % 2 == 0 and horizon > 1:
        weight[-1] = 2.0
    var = (weight * scale**2).sum() / horizon**2
    return (scale / var.sqrt()).float()


def coloured_noise(
    size: Sequence[int],
    beta: float,
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Gaussian noise whose power spectrum along the last dim falls as ``1 / f**beta``.

    Each sequence along the last dim (length ``H``, any ``H >= 1``) is drawn
    in the frequency domain: every rfft coefficient is a complex Gaussian
    scaled by ``f**(-beta/2)`` (the zero frequency takes the lowest non-zero
    frequency's scale; it and the Nyquist term of an even ``H`` are real),
    then transformed back with ``irfft``. The result is stationary along the
    sequence, scaled to unit variance at every step, with zero mean, and
    independent across all other dims. ``beta=0`` is white noise (the
    distribution of ``torch.randn``, not its random stream); ``beta=2`` is
    Brownian-like ("red") noise, iCEM's usual choice. Sequences are periodic
    in ``H`` (the first and last steps are correlated), as in iCEM's sampler.

    Args:
        size: the output shape; the last dim is the one correlated.
        beta: the exponent, ``>= 0``.
        generator: the generator for all draws.
        device: the output device.

    Returns:
        A float32 tensor of shape ``size``.

    Examples:
        >>> import torch
        >>> x = coloured_noise((4000, 32), 2.0, generator=torch.Generator().manual_seed(0))
        >>> lag1 = float((x[:, 1:] * x[:, :-1]).mean())  # red noise: neighbours correlate strongly
        >>> lag1 > 0.8
        True
    """
    size = tuple(int(s) for s in size)
    if not size or any(s < 0 for s in size):
        raise ValueError(f"size must be a non-empty shape, got {size}")
    beta = float(beta)
    if not math.isfinite(beta) or beta < 0:
        raise ValueError(f"beta must be a finite float >= 0, got {beta}")
    horizon = size[-1]
    if horizon < 1:
        raise ValueError(f"the correlated (last) dim must be >= 1, got {horizon}")
    freqs = horizon // 2 + 1
    scale = _spectrum_scale(horizon, beta, device)
    parts = torch.randn((*size[:-1], 2, freqs), generator=generator, device=device)
    real, imag = parts.unbind(-2)
    # real-valued terms: the mean and, for an even H, the Nyquist term (their imaginary parts are dropped)
    real_only = torch.zeros(freqs, dtype=torch.bool, device=real.device)
    real_only[0] = True
    if horizon % 2 == 0 and horizon > 1:
        real_only[-1] = True
    real = torch.where(real_only, real * math.sqrt(2.0), real)
    imag = torch.where(real_only, torch.zeros_like(imag), imag)
    spectrum = torch.complex(real * scale, imag * scale)
    return torch.fft.irfft(spectrum, n=horizon, dim=-1)


def population_schedule(
    num_candidates: int,
    top_k: int,
    optim_steps: int,
    decay: float = 1.0,
    min_population: int | None = None,
) -> list[tuple[int, int]]:
    """The fresh samples and elites of each CEM iteration.

    Iteration ``i`` draws ``K_i = max(round(K / decay**i), min_population)``
    fresh samples (rounded half up) and keeps ``max(2, round(K_i * top_k / K))``
    elites (capped at ``K_i``), so the elite fraction stays ``top_k / K``.
    With ``decay=1`` every iteration is ``(K, top_k)``.

    Args:
        num_candidates: the first iteration's population ``K``.
        top_k: the first iteration's elites.
        optim_steps: the number of iterations.
        decay: the population's decay factor per iteration, ``>= 1``.
        min_population: the floor of ``K_i`` (``2 <= min_population <= K``);
            ``None`` means ``min(2 * top_k, K)``, iCEM's floor.

    Returns:
        ``[(K_i, elites_i)]`` for ``i = 0 .. optim_steps - 1``.

    Examples:
        >>> population_schedule(50, 5, 4, decay=2.0, min_population=10)
        [(50, 5), (25, 3), (13, 2), (10, 2)]
    """
    floor = min(2 * top_k, num_candidates) if min_population is None else min_population
    out = []
    for i in range(optim_steps):
        k = max(round_half_up(num_candidates / decay**i), floor)
        out.append((k, min(k, max(2, round_half_up(k * top_k / num_candidates)))))
    return out


def check_icem_options(
    num_candidates: int,
    noise_beta: float,
    keep_elites: float,
    population_decay: float,
    min_population: int | None,
    return_best: bool,
) -> None:
    """Raises a ValueError naming the first bad iCEM option of :class:`~moprl.planning.CEMPlanner`.

    Examples:
        >>> check_icem_options(200, 2.0, 0.3, 1.25, 32, True)
        >>> check_icem_options(200, 2.0, 1.5, 1.0, None, False)
        Traceback (most recent call last):
        ...
        ValueError: keep_elites must be a fraction in [0, 1], got 1.5
    """

    def number(x) -> bool:
        return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)

    if not number(noise_beta) or noise_beta < 0:
        raise ValueError(f"noise_beta must be a finite float >= 0, got {noise_beta!r}")
    if not number(keep_elites) or not 0.0 <= keep_elites <= 1.0:
        raise ValueError(f"keep_elites must be a fraction in [0, 1], got {keep_elites!r}")
    if not number(population_decay) or population_decay < 1.0:
        raise ValueError(
            f"population_decay must be a finite float >= 1 (1: no decay), got {population_decay!r}"
        )
    if min_population is not None and (
        isinstance(min_population, bool)
        or not isinstance(min_population, int)
        or not 2 <= min_population <= num_candidates
    ):
        raise ValueError(
            f"min_population must be None or an int in [2, num_candidates={num_candidates}], "
            f"got {min_population!r}"
        )
    if not isinstance(return_best, bool):
        raise ValueError(f"return_best must be a bool, got {return_best!r}")


def check_record_sizes(record_population: int | None, record_elites: int | None) -> None:
    """Raises a ValueError unless the plain-CEM sizes of recorded calls are both ``None`` or valid.

    Examples:
        >>> check_record_sizes(200, 20)
        >>> check_record_sizes(200, None)
        Traceback (most recent call last):
        ...
        ValueError: record_population and record_elites go together (both None or both set)
    """

    def is_int(x) -> bool:
        return isinstance(x, int) and not isinstance(x, bool)

    if (record_population is None) != (record_elites is None):
        raise ValueError("record_population and record_elites go together (both None or both set)")
    if record_population is None:
        return
    if not is_int(record_population) or record_population < 2:
        raise ValueError(f"record_population must be None or an int >= 2, got {record_population!r}")
    if not is_int(record_elites) or not 2 <= record_elites <= record_population:
        raise ValueError(f"record_elites must be an int in [2, record_population], got {record_elites!r}")
