"""
The policy fit of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm`: likelihood on labelled steps, each
minibatch's indicator dropped at random, averaged weights, and the episodes an iteration fits on.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.utils import polyak_update, update_learning_rate

from sb3_recap.common import chunking
from sb3_recap.common.buffers import EpisodeBuffer
from sb3_recap.common.policies import DISCARDED, INDICATOR_DROPPED, INDICATOR_POSITIVE, NEGATIVE, POSITIVE
from sb3_recap.common.utils import check_int


class PolicyFit:
    """
    The policy-fit methods of :class:`~sb3_recap.common.episodic.EpisodicAlgorithm` (a mixin: it reads the model's
    settings, policy and random stream).
    """

    def policy_fit_steps(self, n_usable: int) -> int:
        """
        Minibatch steps of one policy fit on ``n_usable`` labelled steps: ``policy_gradient_steps``, or with
        ``policy_epochs`` that many passes over them (at least one minibatch), so the fit grows with the data. The last
        iteration of :meth:`learn` passes ``final_policy_epochs`` times over them where that is set.
        """
        if self.policy_epochs is None:
            return self.policy_gradient_steps
        return max(1, int(np.ceil(self.policy_epochs * n_usable / self.batch_size)))

    def fit_policy(
        self,
        labels: np.ndarray,
        buffer: EpisodeBuffer | None = None,
        weights: np.ndarray | None = None,
        gradient_steps: int | None = None,
    ) -> float:
        """
        Fit the policy by likelihood on the labelled steps of ``buffer``, each minibatch's indicator dropped
        ``indicator_dropout`` of the time. Works outside :meth:`learn` too (an offline refit on saved episodes).

        :param labels: one label per step of ``buffer`` (``labeling.POSITIVE``, ``NEGATIVE`` or ``DISCARDED``).
        :param buffer: the episodes; default: the episode buffer.
        :param weights: per-step loss weights >= 0 (default: ones); steps of weight 0 are not drawn.
        :param gradient_steps: minibatch steps; default :meth:`policy_fit_steps` of the usable steps.
        :return: the mean loss over the steps (NaN when nothing was fitted).
        """
        buffer = self.episode_buffer if buffer is None else buffer
        if buffer is None:
            raise ValueError("fit_policy needs episodes: pass a buffer or collect some first")
        labels = np.asarray(labels)
        if labels.shape != (buffer.n_steps,):
            raise ValueError(f"labels must have one entry per step of the buffer, ({buffer.n_steps},), got {labels.shape}")
        allowed = (POSITIVE, NEGATIVE, DISCARDED)
        if not np.isin(labels, allowed).all():
            raise ValueError(f"labels must be labeling.POSITIVE, NEGATIVE or DISCARDED ({allowed}), got {np.unique(labels)}")
        weights = np.ones(buffer.n_steps) if weights is None else np.asarray(weights, dtype=np.float64)
        if weights.shape != labels.shape or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError(f"weights must be finite, >= 0 and of shape {labels.shape}")
        usable = np.flatnonzero((labels != DISCARDED) & (weights > 0))
        steps = self.policy_fit_steps(len(usable)) if gradient_steps is None else gradient_steps
        check_int("gradient_steps", steps, minimum=0)
        if len(usable) == 0 or steps == 0:
            return float("nan")
        observations = th.as_tensor(buffer.observations, device=self.device)
        episode_ends = np.repeat(buffer.episode_starts + buffer.episode_lengths, buffer.episode_lengths)
        tokens = th.as_tensor(labels.astype(np.int64), device=self.device)
        weights_t = th.as_tensor(weights, dtype=th.float32, device=self.device)
        self.policy.set_training_mode(True)
        learning_rate = self.lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.policy.optimizer, learning_rate)
        if getattr(self, "_logger", None) is not None:  # outside learn() there is no logger yet
            self.logger.record("train/learning_rate", learning_rate)
        losses = []
        parameters = list(self.policy.parameters())
        average = [parameter.detach().clone() for parameter in parameters] if self.policy_ema_decay > 0 else None
        for step in range(steps):
            batch_steps = self._rng.choice(usable, size=self.batch_size)
            chunks, valid = chunking.chunk_targets(buffer.actions, batch_steps, episode_ends, self.action_chunk, buffer.paused)
            batch = th.as_tensor(batch_steps, device=self.device)
            indicators = tokens[batch].clone()
            dropped = th.as_tensor(self._rng.random(self.batch_size) < self.indicator_dropout, device=self.device)
            indicators[dropped] = INDICATOR_DROPPED
            chunks_t, valid_t = th.as_tensor(chunks, device=self.device), th.as_tensor(valid, device=self.device)
            loss = (weights_t[batch] * self.policy.imitation_loss(observations[batch], chunks_t, valid_t, indicators)).mean()
            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()
            losses.append(loss.item())
            if average is not None:
                polyak_update(parameters, average, 1.0 - min(self.policy_ema_decay, (1 + step) / (10 + step)))
        if average is not None:
            with th.no_grad():
                for parameter, averaged in zip(parameters, average, strict=True):
                    parameter.copy_(averaged)
        self.policy.set_training_mode(False)
        self._n_updates += steps
        return float(np.mean(losses))

    def human_action_log_likelihood(self, buffer: EpisodeBuffer) -> np.ndarray:
        """
        Each of the human's steps' (not paused) log-likelihood of its action under the policy conditioned "positive";
        NaN at every other step. Needs a policy with a likelihood (``log_prob``: the Gaussian ``MlpPolicy``).
        """
        human = buffer.interventions & ~buffer.paused
        log_likelihood = np.full(buffer.n_steps, np.nan)
        if human.any():
            with th.no_grad():
                observations = th.as_tensor(buffer.observations[human], device=self.device)
                actions = th.as_tensor(buffer.actions[human], dtype=th.float32, device=self.device)
                indicators = th.full((len(actions),), INDICATOR_POSITIVE, dtype=th.long, device=self.device)
                log_likelihood[human] = self.policy.log_prob(observations, actions, indicators).cpu().numpy()
        return log_likelihood

    def relabelled_episodes(self) -> np.ndarray:
        """
        The episodes this iteration labels and fits the policy on: all of them while the buffer holds at most
        ``relabel_steps`` steps; above it the newest iteration's episodes and a uniform random sample of the older
        ones, whole, up to ``relabel_steps`` steps in all.
        """
        buffer = self.episode_buffer
        every = np.arange(buffer.n_episodes)
        if self.relabel_steps is None or buffer.n_steps <= self.relabel_steps:
            return every
        lengths = buffer.episode_lengths
        newest = buffer.iterations == buffer.iterations.max()
        older = self._rng.permutation(every[~newest])
        room = self.relabel_steps - int(lengths[newest].sum())
        return np.sort(np.concatenate([every[newest], older[np.cumsum(lengths[older]) <= room]]))

    def _relabel_set(self) -> tuple[np.ndarray, EpisodeBuffer]:
        """The :meth:`relabelled_episodes` and a buffer of just them (the episode buffer itself when they are all)."""
        relabelled = self.relabelled_episodes()
        buffer = self.episode_buffer
        return relabelled, (buffer if len(relabelled) == buffer.n_episodes else buffer.subset(relabelled))

    def _reset_policy_for_fit(self) -> None:
        """With ``policy_reset``, every iteration's fit starts from fresh weights (pre-training does not)."""
        if self.policy_reset and self.iteration > 0:
            self.policy = self._make_policy()
