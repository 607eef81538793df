"""Z-score normaliser and the input checks shared by moprl's learned models.

The normaliser keeps its statistics in buffers, so ``state_dict()`` carries
them and a saved model reloads with the statistics it was trained with.

Examples:
    >>> import torch
    >>> from moprl.models import Normalizer
    >>> norm = Normalizer(2)
    >>> x = torch.tensor([[0.0, 10.0], [2.0, 30.0]])
    >>> norm.fit(x)
    >>> norm.normalize(x)
    tensor([[-1., -1.],
            [ 1.,  1.]])
    >>> torch.allclose(norm.denormalize(norm.normalize(x)), x)
    True
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import torch
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["Normalizer", "check_features", "check_finite_rows", "atomic_save"]


def _key_name(key: NestedKey | str) -> str:
    return repr(key)


def check_features(
    tensor: Any,
    key: NestedKey | str,
    dim: int,
    *,
    min_batch_dims: int = 0,
) -> torch.Tensor:
    """Check that ``tensor`` is a floating-point tensor shaped ``[..., dim]``.

    Args:
        tensor: the value to check.
        key: the tensordict key (or argument name) it came from; the error names it.
        dim: the expected size of the last dimension.
        min_batch_dims: the number of leading dims the tensor must at least have.

    Returns:
        ``tensor`` unchanged.

    Raises:
        TypeError: if it is not a floating-point tensor.
        ValueError: if its shape is wrong.

    Examples:
        >>> import torch
        >>> check_features(torch.zeros(3, 2), "observation", 2).shape
        torch.Size([3, 2])
        >>> check_features(torch.zeros(3, 4), "observation", 2)
        Traceback (most recent call last):
        ...
        ValueError: 'observation' must be shaped [..., 2], got (3, 4)
    """
    if not isinstance(tensor, torch.Tensor):
        raise TypeError(f"{_key_name(key)} must be a torch.Tensor, got {type(tensor).__name__}")
    if not tensor.is_floating_point():
        raise TypeError(f"{_key_name(key)} must be a floating-point tensor, got dtype {tensor.dtype}")
    if tensor.ndim < 1 + min_batch_dims or tensor.shape[-1] != dim:
        lead = "..., " if min_batch_dims == 0 else "*, " * min_batch_dims + "..., "
        raise ValueError(f"{_key_name(key)} must be shaped [{lead}{dim}], got {tuple(tensor.shape)}")
    return tensor


def check_finite_rows(**tensors: torch.Tensor) -> None:
    """Refuse training data holding NaN or inf, with a count of the bad rows.

    Every tensor is shaped ``[N, ...]`` with the same ``N``; a row is bad when
    any of its entries, in any of the tensors, is not finite.

    Args:
        **tensors: the named tensors of one data set.

    Raises:
        ValueError: naming the count of bad rows and the keys they were found in.

    Examples:
        >>> import torch
        >>> check_finite_rows(obs=torch.zeros(4, 2))
        >>> bad = torch.zeros(4, 2); bad[1, 0] = float("nan")
        >>> check_finite_rows(obs=bad)
        Traceback (most recent call last):
        ...
        ValueError: training data has 1 of 4 rows with NaN or inf (in 'obs'); clean the data first
    """
    n = None
    bad_rows = None
    where = []
    for name, t in tensors.items():
        flat = (
            t.reshape(1, 1) if t.ndim == 0 else t.reshape(t.shape[0], int(t[0].numel()) if t.shape[0] else 0)
        )
        if n is None:
            n = flat.shape[0]
            bad_rows = torch.zeros(n, dtype=torch.bool, device=t.device)
        elif flat.shape[0] != n:
            raise ValueError(f"{name!r} has {flat.shape[0]} rows, expected {n}")
        bad = ~torch.isfinite(flat).all(-1)
        if bad.any():
            where.append(repr(name))
        bad_rows |= bad
    if bad_rows is not None and bad_rows.any():
        raise ValueError(
            f"training data has {int(bad_rows.sum())} of {n} rows with NaN or inf "
            f"(in {', '.join(where)}); clean the data first"
        )


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, then ``os.replace``.

    A crash mid-write never leaves a truncated checkpoint at ``path``.

    Args:
        obj: what to save (plain containers of tensors, numbers and strings, so
            that it loads with ``weights_only=True``).
        path: the destination.

    Examples:
        >>> import os, tempfile, torch
        >>> path = os.path.join(tempfile.mkdtemp(), "x.pt")
        >>> atomic_save({"w": torch.ones(2)}, path)
        >>> torch.load(path, weights_only=True)["w"]
        tensor([1., 1.])
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".pt")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


class Normalizer(nn.Module):
    """Per-feature z-score statistics stored as buffers.

    ``normalize(x) = (x - mean) / std`` and ``denormalize`` inverts it. Before
    :meth:`fit` is called the statistics are the identity (mean 0, std 1).
    Stds below ``min_std`` are raised to it, so constant features do not blow
    up; with ``constant_std`` set they are set to that value instead.

    Args:
        dim: the number of features (the size of the last dimension).
        min_std: the smallest std used.
        constant_std: the std given to features whose fitted std is below
            ``min_std`` (``None``: ``min_std`` itself). ``1.0`` leaves a
            feature that never varied in the fit data unscaled, so a later
            input that does vary (a contact force first seen online) stays at
            its own scale instead of being divided by ``min_std``.

    Examples:
        >>> import torch
        >>> norm = Normalizer(3)
        >>> bool(norm.fitted)
        False
        >>> norm.fit(torch.randn(100, 3) * 5 + 1)
        >>> bool(norm.fitted), norm.mean.shape
        (True, torch.Size([3]))
        >>> norm = Normalizer(2, constant_std=1.0)
        >>> norm.fit(torch.tensor([[0.0, 5.0], [2.0, 5.0]]))
        >>> norm.std
        tensor([1., 1.])
    """

    mean: torch.Tensor
    std: torch.Tensor
    fitted: torch.Tensor

    def __init__(self, dim: int, min_std: float = 1e-6, constant_std: float | None = None) -> None:
        super().__init__()
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        if min_std <= 0:
            raise ValueError(f"min_std must be > 0, got {min_std}")
        if constant_std is not None and not constant_std > 0:
            raise ValueError(f"constant_std must be > 0 or None, got {constant_std}")
        self.dim = dim
        self.min_std = float(min_std)
        self.constant_std = None if constant_std is None else float(constant_std)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.register_buffer("fitted", torch.tensor(False))

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> None:
        """Fit the statistics to data ``x`` shaped ``[..., dim]`` (all leading dims pooled).

        Args:
            x: the data; it must be finite.
        """
        check_features(x, "x", self.dim)
        flat = x.reshape(-1, self.dim).to(torch.float64)
        if flat.shape[0] == 0:
            raise ValueError("cannot fit a Normalizer on zero rows")
        check_finite_rows(x=flat)
        self.mean.copy_(flat.mean(0).to(self.mean.dtype))
        std = flat.std(0, unbiased=False) if flat.shape[0] > 1 else torch.ones_like(flat[0])
        if self.constant_std is None:
            std = std.clamp_min(self.min_std)
        else:
            std = torch.where(std < self.min_std, torch.full_like(std, self.constant_std), std)
        self.std.copy_(std.to(self.std.dtype))
        self.fitted.fill_(True)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std`` in ``x``'s dtype."""
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``x * std + mean`` in ``x``'s dtype."""
        return x * self.std.to(x.dtype) + self.mean.to(x.dtype)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, fitted={bool(self.fitted)}"
