"""Every tensordict key that moprl reads or writes, in one place.

Library code never spells a key as a literal string: it imports a constant
from here, and every component takes its keys as constructor arguments that
default to these constants.

Conventions:
    * ``OBS`` is the observation the agent sees (the 2-D position for
      Maze-LowDim, a ``[1, 64, 64]`` frame for Maze-Image).
    * In an imagined trajectory (a *candidate item*) of ``H`` steps,
      ``OBS[t]`` is the state reached after taking ``ACTION[t]``; the reward
      of step ``t`` is ``r(OBS[t], ACTION[t])``.
    * ``REWARD`` under ``NEXT`` is the environment's reward. In a real env it
      is the hidden ground truth and only the labeler and evaluation may read
      it. In :class:`~moprl.envs.LearnedModelEnv` it is the planning reward.

Examples:
    >>> from moprl import keys
    >>> keys.OBS, keys.NEXT_OBS
    ('observation', ('next', 'observation'))
"""

from __future__ import annotations

# --- environment ---------------------------------------------------------
OBS = "observation"
ACTION = "action"
NEXT = "next"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
PIXELS = "pixels"
#: The true low-dimensional state, written by pixel envs for evaluation only.
STATE = "state"
#: A simulator's physics state (for planning on the true simulator, a reference only).
SIM_STATE = "sim_state"
NEXT_OBS = (NEXT, OBS)
NEXT_REWARD = (NEXT, REWARD)
NEXT_DONE = (NEXT, DONE)
NEXT_STATE = (NEXT, STATE)
STEP_COUNT = "step_count"
COLLECTOR = "collector"
TRAJ_IDS = (COLLECTOR, "traj_ids")

# --- learned models --------------------------------------------------------
#: The dynamics model's uncertainty (std across ensemble members).
DYN_STD = "dynamics_std"
#: The reward ensemble's mean prediction.
REWARD_HAT = "reward_hat"
#: The reward ensemble's per-member predictions, shape ``[..., E]``.
REWARD_MEMBERS = "reward_members"
#: The normalised RND exploration bonus.
RND_BONUS = "rnd_bonus"

#: The Gaussian parameters of a stochastic policy (SAC actors).
LOC = "loc"
SCALE = "scale"

# --- planner candidates ----------------------------------------------------
CEM_ITER = "cem_iter"
IS_ELITE = "is_elite"
MODEL_RETURN = "model_return"
EPISODE_ID = "episode_id"
STEP_ID = "step_id"
START_ID = "start_id"
START_OBS = "start_observation"
POLICY_VERSION = "policy_version"

# --- preferences -----------------------------------------------------------
#: 1.0 when the first trajectory of a pair is preferred, 0.0 the second, 0.5 a tie.
PREF_LABEL = "label"
#: True when the pair was answered; skipped pairs are masked out of the loss.
PREF_MASK = "label_mask"
PREF_SOURCE = "source"
PREF_TIME = "timestamp"
PREF_LABELER = "labeler_id"
#: Each pair's query id ``(episode, index)``, int64 ``[N, 2]``: the loop's episode that asked it and its rank
#: among that episode's queries. Deterministic, so a resumed run asks the same queries under the same ids;
#: a dataset holds each id once (:meth:`~moprl.preferences.dataset.PreferenceDataset.query_ids`).
QUERY_ID = "query_id"
#: Unix time a person was shown the pair, float64 ``[N]`` (a labeling page's answers; ``PREF_TIME`` is the answer's).
PREF_SHOWN_TIME = "shown_timestamp"
#: A pair's position in its preference dataset, in append order (int64 ``[N]``, written on read): the
#: join key between the dataset and the audit record (:mod:`moprl.preferences.audit`).
PREF_INDEX = "pair_index"
#: The undiscounted ground-truth return of each trajectory, ``[N, 2]``: audit record only, never in a stored pair.
TRUE_RETURN = "true_return"
#: The γ-weighted return the synthetic labeler judged by, ``[N, 2]``: audit record only, like ``TRUE_RETURN``.
PERCEIVED_RETURN = "perceived_return"
#: The fraction of a trajectory's frames in which the image labeler found the agent, ``[N, 2]``: audit record only.
AGENT_FOUND = "agent_found"
INFO_GAIN = "info_gain"
#: Each D-REX trajectory's noise level ε (-1 for a demonstration).
DREX_NOISE = "drex_noise"
#: The score the query strategy ranked by, ``[N]``.
QUERY_SCORE = "query_score"
#: Rows of the candidates each pair was drawn from, ``[N, 2]``.
CANDIDATE_INDEX = "candidate_index"

__all__ = [name for name in dir() if name.isupper()]

# --- state domains (itch, hopper) ---------------------------------------------
#: The itch scratcher tip's own touch force (diagnostics; not part of the state).
TIP_FORCE = "tip_force"
#: The number of full backward torso rotations of a Hopper episode.
ROTATIONS = "rotations"

# --- distributed collection ------------------------------------------------------
#: The collection worker an env step or a candidate came from (int64).
WORKER_ID = "worker_id"
#: The candidates a worker's planner emitted at one real step, ``[*B, M]`` (a sub-tensordict).
CANDIDATES = "candidates"
#: True at the real steps whose ``CANDIDATES`` were recorded (``t_keep``), ``[*B]``.
CANDIDATE_MASK = "candidate_mask"
#: The wall time of the planning call at a real step, in seconds (float32, ``[*B]``).
PLAN_TIME = "plan_time_s"
# --- a learned reward in another pipeline (moprl.transforms) ---------------------
#: The env's own reward, kept by :class:`~moprl.transforms.LearnedRewardTransform` beside the learned one it
#: writes under ``NEXT_REWARD``: for logging and evaluation only, never read by training code.
TRUE_REWARD = "true_reward"
NEXT_TRUE_REWARD = (NEXT, TRUE_REWARD)
# --- the sequence reward (moprl.models.sequence_reward) ----------------------------
#: The episode-start marker (bool ``[*B, 1]``), as torchrl's ``InitTracker`` writes it (its literal name):
#: recurrent states reset to zero where it is True.
IS_INIT = "is_init"
#: The sequence reward's LSTM hidden and cell states, ``[*B, E, num_layers, hidden]``, carried step to step.
REWARD_STATE_H = "reward_state_h"
REWARD_STATE_C = "reward_state_c"
NEXT_REWARD_STATE_H = (NEXT, REWARD_STATE_H)
NEXT_REWARD_STATE_C = (NEXT, REWARD_STATE_C)
# --- the video model (moprl.models.latent, moprl.envs.latent_model_env) ------------
#: The RSSM latent ``[belief | state]``, float ``[*B, belief_dim + state_dim]``: the state of
#: :class:`~moprl.envs.latent_model_env.LatentModelEnv` (its observation) and of its planner candidates' states.
#: Decoded candidate frames go under ``PIXELS`` (uint8 ``[..., H, 1, S, S]``).
LATENT = "latent"
NEXT_LATENT = (NEXT, LATENT)
#: :class:`~moprl.planning.LatentFilter`'s carried state in a real env: the posterior latent of the previous frame
#: at the root, of this frame under ``NEXT`` (declared and zeroed at reset by its ``TensorDictPrimer``).
FILTER_LATENT = "filter_latent"
NEXT_FILTER_LATENT = (NEXT, FILTER_LATENT)
__all__ = [name for name in dir() if name.isupper()]  # again, with the keys appended above
