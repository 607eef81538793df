"""The Maze-Image video model: TorchRL's RSSM parts trained as a stochastic latent video predictor.

:class:`LatentVideoModel` composes the recurrent state-space model parts that
TorchRL ships in :mod:`torchrl.modules.models.model_based`, used as they are:

* :class:`~torchrl.modules.models.model_based.ObsEncoder` (``in_channels=1``) embeds a grayscale frame;
* :class:`~torchrl.modules.models.model_based.RSSMPrior` steps the latent: a GRU belief ``h`` and a
  Gaussian stochastic state ``s`` predicted from ``(s, h, action)`` (the learned prior);
* :class:`~torchrl.modules.models.model_based.RSSMPosterior` corrects ``s`` from the frame's embedding;
* :class:`~torchrl.modules.models.model_based.ObsDecoder` (``out_channels=1``) renders ``(s, h)``.

The latent is one flat tensor ``[h | s]`` of ``belief_dim + state_dim``
features (PlaNet's "features"), written under :data:`moprl.keys.LATENT`.

What this module adds is only what TorchRL lacks for our data: the ELBO (reconstruction plus KL with
free nats) and its training loop on uint8 frame sequences (:meth:`LatentVideoModel.fit`), posterior
filtering (:meth:`~LatentVideoModel.observe`), the prior rollout (:meth:`~LatentVideoModel.imagine`),
decoding to uint8 (:meth:`~LatentVideoModel.decode`) and a weights-only checkpoint.

Two TorchRL parts are not used, for reasons read in their source (0.14.1):

* :class:`~torchrl.objectives.DreamerModelLoss` takes a world model whose
  second member is a reward head trained on the env's reward; ours has no
  env reward (the reward is learned from preferences, apart from the model).
* :class:`~torchrl.modules.models.model_based.RSSMRollout` calls the prior and
  posterior without their ``noise`` argument, so they sample from torch's
  global RNG; moprl draws every sample from an explicit generator. The loop
  here calls the same two modules with noise drawn from the caller's
  generator.

The frame size must be 16, 32 or 64: TorchRL's ``ObsDecoder`` starts from a
``1 x 1`` map and each transposed convolution (stride 2) grows it, so the
kernel sizes fix the output side (``[5, 5, 6, 6]``, TorchRL's default, gives
64; ``[5, 6, 6]`` gives 32 and ``[6, 6]`` 16); the encoder uses as many
stride-2 layers, which leaves a ``2 x 2`` map in each case.

Examples:
    >>> import torch
    >>> model = LatentVideoModel(action_dim=2, frame_size=16, channels=4, belief_dim=8, state_dim=4,
    ...                          hidden_dim=8)
    >>> frames = torch.zeros(3, 5, 1, 16, 16, dtype=torch.uint8)
    >>> latents = model.observe(frames, torch.zeros(3, 5, 2))
    >>> latents.shape
    torch.Size([3, 5, 12])
    >>> model.decode(model.imagine(latents[:, -1], torch.zeros(3, 7, 2))).shape
    torch.Size([3, 7, 1, 16, 16])
"""

from __future__ import annotations

import os
from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn
from torchrl.data import Unbounded
from torchrl.modules.models.model_based import ObsDecoder, ObsEncoder, RSSMPosterior, RSSMPrior

from moprl import keys
from moprl.models.checkpointing import ConfigCheckpoint

__all__ = ["LatentVideoModel", "decode_candidates"]

#: the transposed-convolution kernels that make TorchRL's ObsDecoder output each frame side
_DECODER_KERNELS = {16: [6, 6], 32: [5, 6, 6], 64: [5, 5, 6, 6]}


def _to_float(frames: torch.Tensor) -> torch.Tensor:
    """uint8 ``[0, 255]`` to float ``[-0.5, 0.5]`` (the decoder's target range)."""
    return frames.float() / 255.0 - 0.5


class LatentVideoModel(ConfigCheckpoint, nn.Module):
    """A recurrent state-space video model (RSSM) on grayscale frames, from TorchRL's parts.

    Frames are uint8 ``[..., T, 1, S, S]`` and actions ``[..., T, A]`` (or
    ``T - 1`` of them): ``actions[..., t, :]`` is taken at frame ``t`` and
    leads to frame ``t + 1``; a last action is ignored. The filtered latent
    of frame 0 uses a zero belief and the posterior of the first frame; then
    the prior steps the belief with the previous state and action and the
    posterior corrects the state with each new frame.

    Training maximises the ELBO: per frame, ``0.5 * sum((decode(z_t) - x_t)**2)``
    over pixels (a unit Gaussian, pixels in ``[-0.5, 0.5]``) plus
    ``kl_weight * max(KL(q_t || p_t), free_nats)`` (``p_0 = N(0, I)``),
    averaged over sequences and time, as in PlaNet and Dreamer.

    With ``foreground_weight=w > 0`` each pixel's squared error is weighted by
    ``1 + w * |x - b|``, where ``b`` is the per-pixel median of the training frames (the
    static background, :meth:`fit_background`; :meth:`fit` computes it on its first call).
    On Maze-Image the agent covers about 21 of the 4,096 pixels, and with the plain ELBO the
    model drew the walls and no agent (``docs/results/video_model_quality.md``).

    Args:
        action_dim: the action size ``A``.
        frame_size: the frame side ``S`` (16, 32 or 64).
        channels: the encoder's first-layer channels (doubled each layer) and
            the decoder's last-layer channels.
        belief_dim: the GRU belief size.
        state_dim: the stochastic state size.
        hidden_dim: the hidden width of the prior and posterior MLPs.
        min_std: the lower bound of the prior and posterior stds.
        free_nats: the KL per frame below which it is not penalised.
        kl_weight: the weight of the KL term.
        foreground_weight: the extra weight of pixels that differ from the background
            (``0``: the plain ELBO).

    Examples:
        >>> import torch
        >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
        >>> model.latent_dim
        12
        >>> frames = torch.randint(0, 256, (4, 6, 1, 16, 16), dtype=torch.uint8)
        >>> history = model.fit(frames, torch.zeros(4, 6, 2), epochs=2, batch_size=2,
        ...                     generator=torch.Generator().manual_seed(0))
        >>> len(history)
        2
    """

    def __init__(
        self,
        action_dim: int,
        frame_size: int = 64,
        *,
        channels: int = 32,
        belief_dim: int = 200,
        state_dim: int = 30,
        hidden_dim: int = 200,
        min_std: float = 0.1,
        free_nats: float = 3.0,
        kl_weight: float = 1.0,
        foreground_weight: float = 0.0,
    ) -> None:
        super().__init__()
        for name, value in (("action_dim", action_dim), ("channels", channels), ("belief_dim", belief_dim),
                            ("state_dim", state_dim), ("hidden_dim", hidden_dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if frame_size not in _DECODER_KERNELS:
            raise ValueError(f"frame_size must be one of {sorted(_DECODER_KERNELS)}, got {frame_size!r}")
        if min_std <= 0 or free_nats < 0 or kl_weight < 0 or not foreground_weight >= 0:
            raise ValueError(f"need min_std > 0, free_nats >= 0, kl_weight >= 0, foreground_weight >= 0; got "
                             f"{min_std}, {free_nats}, {kl_weight}, {foreground_weight}")
        kernels = _DECODER_KERNELS[frame_size]
        layers = len(kernels)
        self._config = {
            "action_dim": action_dim, "frame_size": frame_size, "channels": channels, "belief_dim": belief_dim,
            "state_dim": state_dim, "hidden_dim": hidden_dim, "min_std": float(min_std),
            "free_nats": float(free_nats), "kl_weight": float(kl_weight),
        }
        if foreground_weight > 0:  # absent otherwise: the checkpoints of plain models stay as they were
            self._config["foreground_weight"] = float(foreground_weight)
            # NaN until fit_background: the per-pixel median frame, in the decoder's [-0.5, 0.5] range
            self.register_buffer("background", torch.full((1, frame_size, frame_size), float("nan")))
        self.foreground_weight = float(foreground_weight)
        self.action_dim = action_dim
        self.frame_size = frame_size
        self.belief_dim = belief_dim
        self.state_dim = state_dim
        self.free_nats = float(free_nats)
        self.kl_weight = float(kl_weight)
        self.encoder = ObsEncoder(channels=channels, num_layers=layers, in_channels=1)
        embed_dim = channels * 2 ** (layers - 1) * 2 * 2  # a 2 x 2 map is left at every supported size
        self.prior = RSSMPrior(
            Unbounded((action_dim,)), hidden_dim=hidden_dim, rnn_hidden_dim=belief_dim, state_dim=state_dim,
            scale_lb=min_std, action_dim=action_dim,
        )
        self.posterior = RSSMPosterior(
            hidden_dim=hidden_dim, state_dim=state_dim, scale_lb=min_std, rnn_hidden_dim=belief_dim,
            obs_embed_dim=embed_dim,
        )
        self.decoder = ObsDecoder(
            channels=channels, num_layers=layers, kernel_sizes=kernels, latent_dim=belief_dim + state_dim,
            out_channels=1,
        )
        #: frames produced by :meth:`decode` so far (a counter for the cost of showing predictions)
        self.frames_decoded = 0

    # ------------------------------------------------------------------ shapes
    @property
    def latent_dim(self) -> int:
        """The size of the flat latent ``[belief | state]``."""
        return self.belief_dim + self.state_dim

    def split(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(belief, state)`` of a flat latent ``[..., belief_dim + state_dim]``."""
        if latent.shape[-1] != self.latent_dim:
            raise ValueError(f"a latent must be shaped [..., {self.latent_dim}], got {tuple(latent.shape)}")
        return latent[..., : self.belief_dim], latent[..., self.belief_dim:]

    def _check_frames(self, frames: torch.Tensor) -> None:
        s = self.frame_size
        if frames.dtype != torch.uint8 or frames.ndim < 5 or tuple(frames.shape[-3:]) != (1, s, s):
            raise ValueError(f"frames must be uint8 [B, T, 1, {s}, {s}], got {frames.dtype} {tuple(frames.shape)}")

    def _check_actions(self, actions: torch.Tensor, lead: torch.Size, steps: int, what: str) -> torch.Tensor:
        if actions.shape[:-2] != lead or actions.shape[-1] != self.action_dim or actions.shape[-2] < steps:
            raise ValueError(f"{what}: actions must be shaped [{', '.join(map(str, lead))}, >= {steps}, "
                             f"{self.action_dim}], got {tuple(actions.shape)}")
        return actions[..., :steps, :].float()

    @staticmethod
    def _noise(like: torch.Tensor, generator: torch.Generator | None, sample: bool) -> torch.Tensor:
        if not sample:
            return torch.zeros_like(like)
        return torch.randn(like.shape, generator=generator, device=like.device, dtype=like.dtype)

    # ------------------------------------------------------------------ the model
    def step(
        self, latent: torch.Tensor, action: torch.Tensor, *, generator: torch.Generator | None = None,
        sample: bool = True,
    ) -> torch.Tensor:
        """One prior step: the latent ``[..., D]`` reached after ``action [..., A]``.

        Args:
            latent: the current latent.
            action: the action taken.
            generator: draws the stochastic state (``sample=True``).
            sample: sample the state; ``False`` takes the prior mean.
        """
        belief, state = self.split(latent)
        lead = latent.shape[:-1]
        flat = (belief.reshape(-1, self.belief_dim), state.reshape(-1, self.state_dim),
                action.reshape(-1, self.action_dim).to(latent.dtype))
        noise = self._noise(flat[1], generator, sample)
        _, _, state, belief = self.prior(flat[1], flat[0], flat[2], noise=noise)
        return torch.cat([belief, state], -1).reshape(*lead, self.latent_dim)

    def _filter(
        self, frames: torch.Tensor, actions: torch.Tensor | None, generator: torch.Generator | None, sample: bool
    ) -> tuple[torch.Tensor, list[tuple[torch.Tensor, ...]]]:
        """The filtered latents ``[N, T, D]`` and per frame ``(post_mean, post_std, prior_mean, prior_std)``."""
        n, t = frames.shape[:2]
        embed = self.encoder(_to_float(frames.reshape(n * t, 1, self.frame_size, self.frame_size)))
        embed = embed.reshape(n, t, -1)
        belief = embed.new_zeros(n, self.belief_dim)
        state = embed.new_zeros(n, self.state_dim)  # replaced by the first posterior sample
        prior_mean = embed.new_zeros(n, self.state_dim)
        prior_std = embed.new_ones(n, self.state_dim)
        latents, stats = [], []
        for i in range(t):
            if i > 0:
                prior_mean, prior_std, _, belief = self.prior(state, belief, actions[:, i - 1],
                                                              noise=torch.zeros_like(state))
            noise = self._noise(belief.new_empty(n, self.state_dim), generator, sample)
            post_mean, post_std, state = self.posterior(belief, embed[:, i], noise=noise)
            latents.append(torch.cat([belief, state], -1))
            stats.append((post_mean, post_std, prior_mean, prior_std))
        return torch.stack(latents, 1), stats

    def _flat_inputs(
        self, frames: torch.Tensor, actions: torch.Tensor | None, what: str
    ) -> tuple[torch.Size, torch.Tensor, torch.Tensor | None]:
        self._check_frames(frames)
        lead, t = frames.shape[:-4], frames.shape[-4]
        if t > 1 and actions is None:
            raise ValueError(f"{what}: {t} frames need at least {t - 1} actions")
        flat = frames.reshape(-1, *frames.shape[-4:])
        if actions is not None:  # an explicit count: with one frame (t - 1 = 0) the -1 would be ambiguous
            actions = self._check_actions(actions, lead, t - 1, what).reshape(flat.shape[0], t - 1, self.action_dim)
        return lead, flat, actions

    def loss(
        self, frames: torch.Tensor, actions: torch.Tensor | None = None, *, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """The negative ELBO of frame sequences ``[B, T, 1, S, S]`` (see the class docstring).

        Returns:
            ``{"loss", "reconstruction", "kl"}`` (scalars; ``"kl"`` before the free-nats clamp).
        """
        _, flat, flat_actions = self._flat_inputs(frames, actions, "loss")
        latents, stats = self._filter(flat, flat_actions, generator, sample=True)
        belief, state = self.split(latents)
        recon = self.decoder(state, belief)  # [N, T, 1, S, S]
        target = _to_float(flat)
        sq = (recon - target).pow(2)
        if self.foreground_weight > 0:
            if torch.isnan(self.background).any():
                raise RuntimeError("foreground_weight > 0: call fit_background(frames) (or fit) first")
            sq = sq * (1 + self.foreground_weight * (target - self.background).abs())
        reconstruction = 0.5 * sq.sum((-3, -2, -1)).mean()
        kls = []
        for post_mean, post_std, prior_mean, prior_std in stats:
            kl = (torch.log(prior_std / post_std)
                  + (post_std.pow(2) + (post_mean - prior_mean).pow(2)) / (2 * prior_std.pow(2)) - 0.5)
            kls.append(kl.sum(-1))
        kl = torch.stack(kls, 1)  # [N, T]
        total = reconstruction + self.kl_weight * kl.clamp_min(self.free_nats).mean()
        return {"loss": total, "reconstruction": reconstruction.detach(), "kl": kl.mean().detach()}

    @torch.no_grad()
    def fit_background(self, frames: torch.Tensor, max_frames: int = 1024) -> torch.Tensor:
        """Sets the background of the foreground weighting: the per-pixel median of ``frames``.

        Args:
            frames: uint8 ``[..., 1, S, S]``; at most ``max_frames`` of them, evenly spaced, are read.
            max_frames: the most frames read.

        Returns:
            the background ``[1, S, S]`` in the decoder's ``[-0.5, 0.5]`` range.
        """
        if self.foreground_weight <= 0:
            raise RuntimeError("fit_background needs foreground_weight > 0")
        self._check_frames(frames.reshape(1, -1, *frames.shape[-3:]))
        flat = frames.reshape(-1, *frames.shape[-3:])
        idx = torch.linspace(0, flat.shape[0] - 1, min(int(max_frames), flat.shape[0])).round().long()
        self.background.copy_(_to_float(flat[idx]).median(0).values)
        return self.background.clone()

    def fit(
        self,
        frames: torch.Tensor,
        actions: torch.Tensor,
        *,
        epochs: int = 10,
        batch_size: int = 32,
        lr: float = 1e-3,
        chunk_len: int | None = None,
        grad_clip: float = 100.0,
        generator: torch.Generator | None = None,
        progress: Callable[[int, float], None] | None = None,
    ) -> list[float]:
        """Trains the model on frame sequences with Adam; returns the mean loss of each epoch.

        Args:
            frames: uint8 ``[N, T, 1, S, S]`` (kept uint8; each batch is
                converted on the fly).
            actions: ``[N, T, A]`` or ``[N, T - 1, A]``.
            epochs: passes over the ``N`` sequences, in shuffled batches.
            batch_size: sequences per gradient step.
            lr: Adam's learning rate.
            chunk_len: train on a random window of this many frames (one
                offset per batch; ``None``: the whole sequences).
            grad_clip: the gradient-norm clip.
            generator: shuffles, picks windows and draws the latents' noise. With
                ``foreground_weight > 0`` the first call also sets the background.
            progress: called as ``progress(epoch, mean_loss)`` after each epoch (one optimiser
                throughout, so a caller that reports progress keeps Adam's state).
        """
        self._check_frames(frames)
        if frames.ndim != 5:
            raise ValueError(f"fit: frames must be [N, T, 1, S, S], got {tuple(frames.shape)}")
        n, t = frames.shape[:2]
        actions = self._check_actions(actions, frames.shape[:1], t - 1, "fit")
        if not isinstance(epochs, int) or epochs < 1 or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"epochs and batch_size must be positive ints, got {epochs!r}, {batch_size!r}")
        if chunk_len is not None and not 1 <= chunk_len <= t:
            raise ValueError(f"chunk_len must be in [1, {t}], got {chunk_len!r}")
        if self.foreground_weight > 0 and torch.isnan(self.background).any():
            self.fit_background(frames)
        optim = torch.optim.Adam(self.parameters(), lr=lr)
        self.train()
        history = []
        for _ in range(epochs):
            order = torch.randperm(n, generator=generator)
            total, batches = 0.0, 0
            for start in range(0, n, batch_size):
                idx = order[start:start + batch_size]
                x, a = frames[idx], actions[idx]
                if chunk_len is not None and chunk_len < t:
                    offset = int(torch.randint(t - chunk_len + 1, (1,), generator=generator))
                    x, a = x[:, offset:offset + chunk_len], a[:, offset:offset + chunk_len - 1]
                loss = self.loss(x, a, generator=generator)["loss"]
                optim.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.parameters(), grad_clip)
                optim.step()
                total += float(loss.detach())
                batches += 1
            history.append(total / batches)
            if progress is not None:
                progress(len(history), history[-1])
        self.eval()
        return history

    @torch.no_grad()
    def observe(
        self, frames: torch.Tensor, actions: torch.Tensor | None = None, *,
        generator: torch.Generator | None = None, sample: bool = False,
    ) -> torch.Tensor:
        """Filters frame sequences ``[..., T, 1, S, S]`` into latents ``[..., T, D]`` (the posterior).

        Args:
            frames: uint8 frames.
            actions: ``[..., T, A]`` or ``[..., T - 1, A]`` (``None`` for one frame).
            generator: draws the states when ``sample``.
            sample: sample the posterior state; ``False`` (default) takes its mean.
        """
        lead, flat, flat_actions = self._flat_inputs(frames, actions, "observe")
        latents, _ = self._filter(flat, flat_actions, generator, sample)
        return latents.reshape(*lead, flat.shape[1], self.latent_dim)

    @torch.no_grad()
    def imagine(
        self, latent: torch.Tensor, actions: torch.Tensor, *, generator: torch.Generator | None = None,
        sample: bool = True,
    ) -> torch.Tensor:
        """Rolls the prior out open loop: latents ``[..., H, D]``, entry ``k`` reached after ``actions[..., k, :]``.

        Args:
            latent: the start latents ``[..., D]``.
            actions: ``[..., H, A]`` with the same leading dims.
            generator: draws the states when ``sample``.
            sample: sample each prior state; ``False`` takes the prior means.
        """
        actions = self._check_actions(actions, latent.shape[:-1], actions.shape[-2], "imagine")
        out = []
        for k in range(actions.shape[-2]):
            latent = self.step(latent, actions[..., k, :], generator=generator, sample=sample)
            out.append(latent)
        return torch.stack(out, -2)

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Renders latents ``[..., D]`` as uint8 frames ``[..., 1, S, S]`` (counted in :attr:`frames_decoded`)."""
        belief, state = self.split(latents)
        lead = latents.shape[:-1]
        flat = self.decoder(state.reshape(-1, self.state_dim), belief.reshape(-1, self.belief_dim))
        self.frames_decoded += flat.shape[0]
        frames = ((flat + 0.5).clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
        return frames.reshape(*lead, 1, self.frame_size, self.frame_size)

    @torch.no_grad()
    def predict(
        self, frames: torch.Tensor, actions: torch.Tensor, *, context: int = 1,
        generator: torch.Generator | None = None, sample: bool = False,
    ) -> torch.Tensor:
        """Open-loop video prediction: the frames after the first ``context`` ones, ``[..., T - context, 1, S, S]``.

        The model filters ``frames[..., :context]`` and then imagines the rest
        from ``actions [..., T - 1 (or T), A]`` alone (it sees no later frame).
        """
        t = frames.shape[-4]
        if not 1 <= context < t:
            raise ValueError(f"context must be in [1, {t - 1}], got {context!r}")
        actions = self._check_actions(actions, frames.shape[:-4], t - 1, "predict")
        start = self.observe(frames[..., :context, :, :, :], actions[..., : context - 1, :],
                             generator=generator, sample=sample)[..., -1, :]
        return self.decode(self.imagine(start, actions[..., context - 1:, :], generator=generator, sample=sample))

    # ------------------------------------------------------------------ save/load
    @classmethod
    def load(cls, path: str | os.PathLike) -> LatentVideoModel:
        """Rebuilds a model saved by :meth:`save` (``torch.load(..., weights_only=True)``)."""
        ckpt = torch.load(path, weights_only=True, map_location="cpu")
        if not isinstance(ckpt, dict) or ckpt.get("class") != cls.__name__:
            found = ckpt.get("class") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise ValueError(f"{path} holds a {found!r}, not a {cls.__name__}")
        model = cls(**ckpt["config"])
        model.load_state_dict(ckpt["state_dict"])
        return model.eval()


@torch.no_grad()
def decode_candidates(
    model: LatentVideoModel,
    candidates: TensorDictBase,
    *,
    latent_key: NestedKey = keys.LATENT,
    frames_key: NestedKey = keys.PIXELS,
    start_frames_key: NestedKey | None = None,
) -> TensorDictBase:
    """Adds the decoded frames of recorded planner candidates, in place.

    The planner records only the kept candidates, never its population, so
    this decodes ``M`` items per start state (``M * H`` frames).

    Args:
        model: the video model whose latents the candidates hold.
        candidates: e.g. :meth:`moprl.planning.CEMPlanner.pop_candidates` from a
            :class:`~moprl.envs.latent_model_env.LatentModelEnv`, holding
            ``latent_key [..., H, D]`` (and ``START_OBS [..., D]``, the start latent).
        latent_key: where the latents are.
        frames_key: where the uint8 frames ``[..., H, 1, S, S]`` go.
        start_frames_key: if given, also decode ``START_OBS`` to ``[..., 1, S, S]`` there.

    Returns:
        ``candidates``, with the frames added.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> model = LatentVideoModel(2, frame_size=16, channels=4, belief_dim=8, state_dim=4, hidden_dim=8)
        >>> cands = TensorDict({keys.LATENT: torch.zeros(3, 6, 5, 12)}, [3, 6])
        >>> decode_candidates(model, cands)[keys.PIXELS].shape
        torch.Size([3, 6, 5, 1, 16, 16])
    """
    latents = candidates.get(latent_key, None)
    if latents is None:
        raise KeyError(f"decode_candidates: no latents under {latent_key!r}; the candidates hold "
                       f"{sorted(map(str, candidates.keys(True, True)))}")
    if latents.shape[-1] != model.latent_dim or latents.ndim < candidates.batch_dims + 2:
        raise ValueError(f"decode_candidates: {latent_key!r} must be shaped [*batch, H, {model.latent_dim}], "
                         f"got {tuple(latents.shape)}")
    candidates.set(frames_key, model.decode(latents))
    if start_frames_key is not None:
        candidates.set(start_frames_key, model.decode(candidates.get(keys.START_OBS)))
    return candidates
