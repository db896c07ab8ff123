"""The advantage-conditioned actor: a Gaussian MLP whose input includes the improvement indicator."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

# Indicator tokens fed to the actor's embedding.
INDICATOR_NEGATIVE = 0
INDICATOR_POSITIVE = 1
INDICATOR_DROPPED = 2  # the unconditional model (indicator dropout, and the other half of guidance)

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class AdvantageConditionedPolicy(BasePolicy):
    """
    Gaussian actor ``pi(a | s, I)`` conditioned on the binary improvement indicator I (positive / negative /
    dropped), trained by maximum likelihood on labelled steps; it acts conditioned on "positive".

    With ``guidance`` beta, acting samples from ``pi(a|s)^(1-beta) * pi(a|s, positive)^beta``, which for diagonal
    Gaussians is again Gaussian: precisions combine linearly and the mean is the precision-weighted mean. Beta = 1
    is plain conditioning. For beta > 1 the unconditional precision enters with a negative weight; where that would
    make a precision non-positive it is floored at ``min_guided_precision_ratio`` times the conditional one.

    :param observation_space: Box observation space.
    :param action_space: Box action space.
    :param lr_schedule: learning-rate schedule of the optimizer.
    :param net_arch: hidden layer sizes.
    :param activation_fn: activation between layers.
    :param indicator_embedding_dim: size of the learned indicator embedding.
    :param guidance: guidance weight beta >= 1 (1: plain conditioning).
    :param min_guided_precision_ratio: floor of the guided precision, relative to the conditional precision.
    :param features_extractor_class: SB3 features extractor (flatten by default).
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: SB3's image normalisation flag.
    :param optimizer_class: optimizer class.
    :param optimizer_kwargs: optimizer keyword arguments (without the learning rate).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        indicator_embedding_dim: int = 16,
        guidance: float = 1.0,
        min_guided_precision_ratio: float = 0.1,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=False,
        )
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"AdvantageConditionedPolicy needs a Box action space, got {action_space}")
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.indicator_embedding_dim = indicator_embedding_dim
        self.guidance = guidance
        self.min_guided_precision_ratio = min_guided_precision_ratio
        self._build(lr_schedule)

    @property
    def guidance(self) -> float:
        return self._guidance

    @guidance.setter
    def guidance(self, value: float) -> None:
        if not (float(value) >= 1.0):
            raise ValueError(f"guidance must be >= 1 (1 is plain conditioning), got {value!r}")
        self._guidance = float(value)

    def _build(self, lr_schedule: Schedule) -> None:
        self.features_extractor = self.make_features_extractor()
        action_dim = int(self.action_space.shape[0])
        self.indicator_embedding = nn.Embedding(3, self.indicator_embedding_dim)
        input_dim = self.features_extractor.features_dim + self.indicator_embedding_dim
        self.trunk = nn.Sequential(*create_mlp(input_dim, -1, self.net_arch, self.activation_fn))
        last = self.net_arch[-1] if self.net_arch else input_dim
        self.mean_head = nn.Linear(last, action_dim)
        self.log_std_head = nn.Linear(last, action_dim)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            indicator_embedding_dim=self.indicator_embedding_dim,
            guidance=self.guidance,
            min_guided_precision_ratio=self.min_guided_precision_ratio,
            lr_schedule=self._dummy_schedule,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def gaussian(self, observations: PyTorchObs, indicators: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and log standard deviation of ``pi(a | s, I)`` for indicator tokens of shape (batch,)."""
        features = self.extract_features(observations, self.features_extractor)
        latent = self.trunk(th.cat([features, self.indicator_embedding(indicators)], dim=1))
        log_std = self.log_std_head(latent).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean_head(latent), log_std

    def log_prob(self, observations: PyTorchObs, actions: th.Tensor, indicators: th.Tensor) -> th.Tensor:
        """Log-likelihood of actions under ``pi(a | s, I)``, shape (batch,)."""
        mean, log_std = self.gaussian(observations, indicators)
        return th.distributions.Normal(mean, log_std.exp()).log_prob(actions).sum(dim=-1)

    def guided_gaussian(self, observations: PyTorchObs, guidance: float | None = None) -> tuple[th.Tensor, th.Tensor]:
        """Mean and standard deviation of the guided "positive" distribution (beta = ``guidance``)."""
        beta = self.guidance if guidance is None else float(guidance)
        if not beta >= 1.0:
            raise ValueError(f"guidance must be >= 1 (1 is plain conditioning), got {guidance!r}")
        batch = len(observations)
        positive = th.full((batch,), INDICATOR_POSITIVE, dtype=th.long, device=self.device)
        mean_c, log_std_c = self.gaussian(observations, positive)
        if beta == 1.0:
            return mean_c, log_std_c.exp()
        mean_u, log_std_u = self.gaussian(observations, th.full_like(positive, INDICATOR_DROPPED))
        precision_c, precision_u = th.exp(-2 * log_std_c), th.exp(-2 * log_std_u)
        precision = (1 - beta) * precision_u + beta * precision_c
        precision = th.maximum(precision, self.min_guided_precision_ratio * precision_c)
        mean = ((1 - beta) * precision_u * mean_u + beta * precision_c * mean_c) / precision
        return mean, precision.rsqrt()

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean, std = self.guided_gaussian(observation)
        if deterministic:
            return mean
        return mean + std * th.randn_like(mean)
