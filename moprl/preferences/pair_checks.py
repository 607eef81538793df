"""What a stored preference pair must be: the checks :class:`~moprl.preferences.dataset.PreferenceDataset`
runs before it writes a batch (types, shapes, the label range, no ground-truth key, new query ids)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase

if TYPE_CHECKING:
    from moprl.preferences.dataset import PreferenceDataset

__all__ = ["check_pairs"]


def check_pairs(ds: PreferenceDataset, pairs: TensorDictBase, source: str, labeler_id: str) -> int:
    """Checks a batch of pairs before ``ds`` stores it; returns ``N``.

    Raises:
        TypeError, KeyError, ValueError: one message per problem (a ground-truth key, a shape, a held query id).
    """
    from moprl.preferences.dataset import SOURCE_CODES, SOURCES  # the dataset module imports this one

    if not isinstance(pairs, TensorDictBase):
        raise TypeError(f"pairs must be a TensorDict, got {type(pairs)}")
    if source not in SOURCE_CODES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if not isinstance(labeler_id, str) or not labeler_id:
        raise ValueError(f"labeler_id must be a non-empty str, got {labeler_id!r}")
    if pairs.batch_dims != 1 or pairs.batch_size[0] < 1:
        raise ValueError(f"pairs must have a non-empty batch [N], got {tuple(pairs.batch_size)}")
    n = pairs.batch_size[0]
    leaked = ds._ground_truth_in(pairs)
    if leaked:
        raise ValueError(
            f"pairs carry ground-truth keys {leaked}: a stored pair holds only what a person could give; "
            "keep the ground truth in the audit record (moprl.preferences.audit.AuditLog)"
        )
    names = pairs.keys(include_nested=True)
    for key in (ds.obs_key, ds.label_key, ds.mask_key):
        if key not in names:
            raise KeyError(f"pairs lack the key {key!r}")
    obs = pairs.get(ds.obs_key)
    if obs.ndim < 3 or obs.shape[1] != 2:
        raise ValueError(
            f"pairs key {ds.obs_key!r} must be shaped [N, 2, H, ...], got {tuple(obs.shape)}"
        )
    if ds.horizon is not None and obs.shape[2] != ds.horizon:
        raise ValueError(
            f"pairs key {ds.obs_key!r} has H={obs.shape[2]}, the dataset's horizon is {ds.horizon}"
        )
    label, mask = pairs.get(ds.label_key), pairs.get(ds.mask_key)
    if label.shape != (n,) or not label.is_floating_point():
        raise ValueError(
            f"pairs key {ds.label_key!r} must be a float tensor [N]=[{n}], got {label.dtype} {tuple(label.shape)}"
        )
    if ((label < 0) | (label > 1) | label.isnan()).any():
        raise ValueError(f"pairs key {ds.label_key!r} must lie in [0, 1]")
    if mask.shape != (n,) or mask.dtype != torch.bool:
        raise ValueError(
            f"pairs key {ds.mask_key!r} must be a bool tensor [N]=[{n}], got {mask.dtype} {tuple(mask.shape)}"
        )
    if ds._chunks:
        ref = ds._chunks[0].data
        for key in (ds.obs_key, ds.action_key):
            if key in ref.keys(include_nested=True) and key in names:
                want, got = ref.get(key), pairs.get(key)
                if want.shape[1:] != got.shape[1:] or want.dtype != got.dtype:
                    raise ValueError(
                        f"pairs key {key!r} has per-pair shape {tuple(got.shape[1:])} and dtype "
                        f"{got.dtype}, but the dataset holds {tuple(want.shape[1:])} {want.dtype}"
                    )
    if ds.query_key in names:
        qid = pairs.get(ds.query_key)
        if qid.shape != (n, 2) or qid.is_floating_point() or qid.dtype == torch.bool:
            raise ValueError(f"pairs key {ds.query_key!r} must be an int tensor [N, 2]=[{n}, 2] of "
                             f"(episode, index), got {qid.dtype} {tuple(qid.shape)}")
        ids = ds._ids_of(pairs)
        held = sorted({q for q in ids if q in ds._query_ids})
        if held or len(set(ids)) != n:
            raise ValueError(f"query ids must be new and distinct: the dataset holds {held}" if held
                             else "query ids must be distinct within an append")
    if ds.time_key in names and pairs.get(ds.time_key).shape != (n,):
        raise ValueError(
            f"pairs key {ds.time_key!r} must be shaped [N]=[{n}], got {tuple(pairs.get(ds.time_key).shape)}"
        )
    return n
