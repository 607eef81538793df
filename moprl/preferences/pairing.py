"""Index helpers of the query selector: distinct trajectories and the enumeration of pairs.

Examples:
    >>> import torch
    >>> seqs = torch.tensor([[0.0, 1.0], [2.0, 3.0], [0.0, 1.0], [0.0, 1.0]])
    >>> distinct_rows(torch.tensor([0, 0, 0, 1]), seqs).tolist()  # row 2 repeats row 0 (same start id)
    [0, 1, 3]
    >>> i, j = triangular_pair(torch.arange(3), torch.tensor(3))
    >>> list(zip(i.tolist(), j.tolist()))
    [(0, 1), (0, 2), (1, 2)]
"""

from __future__ import annotations

import torch

__all__ = ["distinct_rows", "triangular_pair"]


def distinct_rows(start_ids: torch.Tensor, sequences: torch.Tensor) -> torch.Tensor:
    """The rows that are the first of each distinct ``(start id, sequence)``, in their order.

    A trajectory can appear more than once among a planner call's candidates
    (an elite carried into a later iteration); pairing its copies would ask a
    labeler to compare a trajectory with itself.

    Args:
        start_ids: ``[M]`` integer start ids.
        sequences: ``[M, ...]`` what makes two rows the same trajectory (the actions).

    Returns:
        ``[M']`` int64 row indices, increasing; ``arange(M)`` when every row is distinct.
    """
    m = start_ids.shape[0]
    if sequences.shape[0] != m:
        raise ValueError(f"sequences must have {m} rows like the start ids, got {tuple(sequences.shape)}")
    rows = torch.cat([start_ids.reshape(m, 1).to(torch.float64), sequences.reshape(m, -1).to(torch.float64)], 1)
    _, inverse = torch.unique(rows, dim=0, return_inverse=True)
    first = torch.full((int(inverse.max()) + 1 if m else 0,), m, dtype=torch.long, device=start_ids.device)
    first.scatter_reduce_(0, inverse, torch.arange(m, device=start_ids.device), reduce="amin")
    return torch.sort(first).values


def triangular_pair(k: torch.Tensor, n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Map a flat index ``k`` in ``[0, n(n-1)/2)`` to the pair ``(i, j)``, ``i < j``.

    Rows of the strict upper triangle are enumerated in order:
    ``(0,1), (0,2), …, (0,n-1), (1,2), …``.
    """
    kf = k.double()
    nf = n.double()
    i = nf - 2 - torch.floor(torch.sqrt(-8 * kf + 4 * nf * (nf - 1) - 7) / 2 - 0.5)
    i = i.long()
    # Fix any off-by-one from floating point.
    start = i * (2 * n - i - 1) // 2
    too_far = start > k
    i = torch.where(too_far, i - 1, i)
    start = i * (2 * n - i - 1) // 2
    nxt = (i + 1) * (2 * n - i - 2) // 2
    past = k >= nxt
    i = torch.where(past, i + 1, i)
    start = i * (2 * n - i - 1) // 2
    j = k - start + i + 1
    return i, j
