"""
The indicator-conditioned actors RECAP trains (pi*0.6, https://arxiv.org/abs/2511.14759), and HG-DAgger with
every step positive: a Gaussian MLP (``GaussianActorPolicy``, RECAP's ``"MlpPolicy"``) and a conditional
flow-matching MLP (``FlowMatchingPolicy``, ``"FlowMlpPolicy"``). Both are advantage-conditioned: they take the
improvement indicator as an input, predict a chunk of ``action_chunk`` future actions, and act conditioned on
"positive" with classifier-free guidance.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_recap.common.utils import check_guidance, check_int, check_net_arch

# Indicator tokens fed to the actor's embedding.
INDICATOR_NEGATIVE = 0
INDICATOR_POSITIVE = 1
INDICATOR_DROPPED = 2  # the unconditional model (indicator dropout, and the other half of guidance)

# A stored step's label: positive or negative (the indicator it is fitted with), or discarded (not fitted on).
POSITIVE = INDICATOR_POSITIVE
NEGATIVE = INDICATOR_NEGATIVE
DISCARDED = -1

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class IndicatorConditionedPolicy(BasePolicy):
    """
    What RECAP's actors share: the features extractor, the indicator embedding, the guidance weight, and a chunk of
    ``action_chunk`` future actions per observation. ``predict`` and ``forward`` return the chunk's first action;
    RECAP executes whole chunks (:mod:`sb3_recap.common.chunking`).

    Subclasses implement :meth:`imitation_loss` (per-sample loss of labelled action chunks) and
    :meth:`predict_chunk` (the guided "positive" chunk).
    """

    # the sampling noise's scale when not deterministic (a temperature): RECAP's learn sets it while the robot collects
    noise_scale: float = 1.0

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | None,
        activation_fn: type[nn.Module],
        indicator_embedding_dim: int,
        guidance: float,
        action_chunk: int,
        features_extractor_class: type[BaseFeaturesExtractor],
        features_extractor_kwargs: dict[str, Any] | None,
        normalize_images: bool,
        optimizer_class: type[th.optim.Optimizer],
        optimizer_kwargs: dict[str, Any] | None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=False,
        )
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(f"{type(self).__name__} needs a flat Box action space, got {action_space}")
        check_int("action_chunk", action_chunk)
        check_net_arch("net_arch", net_arch)
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.indicator_embedding_dim = indicator_embedding_dim
        self.guidance = guidance
        self.action_chunk = action_chunk
        self.action_dim = int(action_space.shape[0])
        self.features_extractor = self.make_features_extractor()
        self.indicator_embedding = nn.Embedding(3, self.indicator_embedding_dim)

    @property
    def guidance(self) -> float:
        return self._guidance

    @guidance.setter
    def guidance(self, value: float) -> None:
        self._guidance = check_guidance(value)

    @property
    def chunk_dim(self) -> int:
        """Size of a flattened action chunk."""
        return self.action_chunk * self.action_dim

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            indicator_embedding_dim=self.indicator_embedding_dim,
            guidance=self.guidance,
            action_chunk=self.action_chunk,
            lr_schedule=self._dummy_schedule,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def imitation_loss(
        self, observations: PyTorchObs, action_chunks: th.Tensor, valid: th.Tensor, indicators: th.Tensor
    ) -> th.Tensor:
        """
        Per-sample loss, shape (batch,), of labelled action chunks.

        :param observations: the chunks' first observations.
        :param action_chunks: shape (batch, action_chunk, action_dim).
        :param valid: shape (batch, action_chunk): which chunk steps exist (the others are padding, not learned).
        :param indicators: indicator tokens, shape (batch,).
        """
        raise NotImplementedError

    def predict_chunk(self, observations: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """The guided "positive" action chunk, shape (batch, action_chunk, action_dim)."""
        raise NotImplementedError

    @staticmethod
    def _mean_over_valid(per_step: th.Tensor, valid: th.Tensor) -> th.Tensor:
        # a chunk's loss is the mean over its existing steps, so short chunks at an episode's end weigh like full ones
        valid = valid.to(per_step.dtype)
        return (per_step * valid).sum(dim=1) / valid.sum(dim=1).clamp(min=1.0)

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self.predict_chunk(observation, deterministic)[:, 0]


class GaussianActorPolicy(IndicatorConditionedPolicy):
    """
    Gaussian actor ``pi(a | s, I)`` conditioned on the binary improvement indicator I (positive / negative /
    dropped), trained by maximum likelihood on labelled steps; it acts conditioned on "positive" (pi*0.6's
    advantage-conditioned policy, https://arxiv.org/abs/2511.14759, with a Gaussian head).

    With ``guidance`` beta, acting samples from ``pi(a|s)^(1-beta) * pi(a|s, positive)^beta``, which for diagonal
    Gaussians is again Gaussian: precisions combine linearly and the mean is the precision-weighted mean. Beta = 1
    is plain conditioning. For beta > 1 the unconditional precision enters with a negative weight; where that would
    make a precision non-positive it is floored at ``min_guided_precision_ratio`` times the conditional one.
    With ``action_chunk`` H > 1 the Gaussian is over the H future actions (diagonal).

    With ``censored_likelihood`` (the default) an action component stored at a bound of the action space counts as
    censored: its likelihood is the Gaussian's mass beyond the bound, not its density at it (a Tobit model). The env
    clips every action, so a stored 1.0 means "1.0 or more"; the plain density would read it as exactly 1.0 and pull
    the mean of noisy, often-clipped actions (a human's, or the robot's own samples) towards zero: a slow policy.

    :param observation_space: Box observation space.
    :param action_space: Box action space.
    :param lr_schedule: learning-rate schedule of the optimizer.
    :param net_arch: hidden layer sizes.
    :param activation_fn: activation between layers.
    :param indicator_embedding_dim: size of the learned indicator embedding.
    :param guidance: guidance weight beta >= 1 (1: plain conditioning).
    :param action_chunk: future actions predicted per observation (RECAP's ``action_chunk``).
    :param min_guided_precision_ratio: floor of the guided precision, relative to the conditional precision.
    :param censored_likelihood: treat action components at the action space's bounds as censored (clipped), see above.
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
        action_chunk: int = 1,
        min_guided_precision_ratio: float = 0.1,
        censored_likelihood: bool = True,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            indicator_embedding_dim=indicator_embedding_dim,
            guidance=guidance,
            action_chunk=action_chunk,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        self.min_guided_precision_ratio = min_guided_precision_ratio
        self.censored_likelihood = bool(censored_likelihood)
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        input_dim = self.features_extractor.features_dim + self.indicator_embedding_dim
        self.trunk = nn.Sequential(*create_mlp(input_dim, -1, self.net_arch, self.activation_fn))
        last = self.net_arch[-1] if self.net_arch else input_dim
        self.mean_head = nn.Linear(last, self.chunk_dim)
        self.log_std_head = nn.Linear(last, self.chunk_dim)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(min_guided_precision_ratio=self.min_guided_precision_ratio, censored_likelihood=self.censored_likelihood)
        return data

    def gaussian(self, observations: PyTorchObs, indicators: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and log standard deviation of ``pi(a | s, I)``, each (batch, action_chunk * action_dim)."""
        features = self.extract_features(observations, self.features_extractor)
        latent = self.trunk(th.cat([features, self.indicator_embedding(indicators)], dim=1))
        log_std = self.log_std_head(latent).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean_head(latent), log_std

    def component_log_likelihood(self, mean: th.Tensor, log_std: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        Per-component log-likelihood of flattened action chunks, shape (batch, chunk_dim): the Gaussian density, or
        with ``censored_likelihood`` the Gaussian's log mass beyond the bound for components stored at a bound.
        """
        log_density = th.distributions.Normal(mean, log_std.exp()).log_prob(actions)
        if not self.censored_likelihood:
            return log_density
        low, high = self._bounds(actions)
        # log P(a <= low) = log Phi((low - mean) / std) and log P(a >= high) = log Phi((mean - high) / std)
        inverse_std = th.exp(-log_std)
        log_below = th.special.log_ndtr((low - mean) * inverse_std)
        log_above = th.special.log_ndtr((mean - high) * inverse_std)
        return th.where(actions <= low, log_below, th.where(actions >= high, log_above, log_density))

    def _bounds(self, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        # the action space's bounds repeated over the chunk; infinite bounds never censor
        low = th.as_tensor(self.action_space.low, dtype=actions.dtype, device=actions.device).repeat(self.action_chunk)
        high = th.as_tensor(self.action_space.high, dtype=actions.dtype, device=actions.device).repeat(self.action_chunk)
        return low, high

    def log_prob(self, observations: PyTorchObs, actions: th.Tensor, indicators: th.Tensor) -> th.Tensor:
        """Log-likelihood of (flattened) action chunks under ``pi(a | s, I)``, shape (batch,)."""
        mean, log_std = self.gaussian(observations, indicators)
        return self.component_log_likelihood(mean, log_std, actions).sum(dim=-1)

    def imitation_loss(
        self, observations: PyTorchObs, action_chunks: th.Tensor, valid: th.Tensor, indicators: th.Tensor
    ) -> th.Tensor:
        """Negative log-likelihood of each chunk's existing steps (for ``action_chunk=1``: ``-log_prob``)."""
        mean, log_std = self.gaussian(observations, indicators)
        batch = len(action_chunks)
        log_prob = self.component_log_likelihood(mean, log_std, action_chunks.reshape(batch, -1))
        return -self._mean_over_valid(log_prob.reshape(batch, self.action_chunk, self.action_dim).sum(dim=-1), valid)

    def guided_gaussian(self, observations: PyTorchObs, guidance: float | None = None) -> tuple[th.Tensor, th.Tensor]:
        """Mean and standard deviation of the guided "positive" distribution (beta = ``guidance``)."""
        beta = self.guidance if guidance is None else check_guidance(guidance)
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

    def predict_chunk(self, observations: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean, std = self.guided_gaussian(observations)
        if not deterministic and self.noise_scale != 1.0:
            std = std * self.noise_scale
        chunk = mean if deterministic else mean + std * th.randn_like(mean)
        return chunk.reshape(len(chunk), self.action_chunk, self.action_dim)


class FlowMatchingPolicy(IndicatorConditionedPolicy):
    """
    Conditional flow-matching actor (``"FlowMlpPolicy"``), the MLP-scale analogue of pi0's action expert (pi0,
    https://arxiv.org/abs/2410.24164; advantage-conditioned as in pi*0.6, https://arxiv.org/abs/2511.14759): an MLP
    velocity field ``v(x, tau | s, I)`` carries Gaussian noise (tau = 0) to an action chunk (tau = 1).

    Training (:meth:`imitation_loss`): for a labelled chunk ``a``, noise ``eps`` and ``tau ~ U(0, 1)``, the point
    ``x = (1 - tau) eps + tau a`` is regressed onto the straight path's velocity ``a - eps`` (rectified flow), with
    the indicator dropped at RECAP's ``indicator_dropout`` rate so the same net is also the unconditional model.
    Acting integrates ``n_integration_steps`` Euler steps from noise with classifier-free guidance on the velocity,
    ``v = v_uncond + beta (v_cond - v_uncond)``; beta = 1 is plain conditioning (one net evaluation a step, not
    two). Deterministic acting starts from one fixed noise vector (zero, or a seeded draw with ``noise_seed``), so the
    same observation always gives the same action. Sampled chunks are not squashed; SB3's ``predict`` and RECAP clip
    to the action space.

    :param observation_space: Box observation space.
    :param action_space: Box action space.
    :param lr_schedule: learning-rate schedule of the optimizer.
    :param net_arch: hidden layer sizes of the velocity field.
    :param activation_fn: activation between layers (smooth by default: the ODE integrates the field).
    :param indicator_embedding_dim: size of the learned indicator embedding.
    :param guidance: guidance weight beta >= 1 (1: plain conditioning).
    :param action_chunk: future actions predicted per observation (RECAP's ``action_chunk``).
    :param n_integration_steps: Euler steps from noise to action, >= 1.
    :param time_embedding_dim: size of the sinusoidal embedding of the flow time tau (even).
    :param noise_seed: where deterministic acting starts: None, the noise distribution's centre (zero); an int, a
        standard-normal draw with that seed. One draw is a typical noise vector, so starting every step from it
        biases every action the same way (the README's "Flow policy" has a measurement).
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
        activation_fn: type[nn.Module] = nn.SiLU,
        indicator_embedding_dim: int = 16,
        guidance: float = 1.0,
        action_chunk: int = 1,
        n_integration_steps: int = 10,
        time_embedding_dim: int = 16,
        noise_seed: int | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            indicator_embedding_dim=indicator_embedding_dim,
            guidance=guidance,
            action_chunk=action_chunk,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
        check_int("n_integration_steps", n_integration_steps)
        check_int("time_embedding_dim", time_embedding_dim, minimum=2)
        if time_embedding_dim % 2:
            raise ValueError(f"time_embedding_dim must be an even integer >= 2, got {time_embedding_dim!r}")
        self.n_integration_steps = n_integration_steps
        self.time_embedding_dim = time_embedding_dim
        if noise_seed is not None and (isinstance(noise_seed, bool) or not isinstance(noise_seed, int)):
            raise ValueError(f"noise_seed must be None (start from zero) or an integer seed, got {noise_seed!r}")
        self.noise_seed = noise_seed
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        input_dim = self.features_extractor.features_dim + self.indicator_embedding_dim + self.chunk_dim
        input_dim += self.time_embedding_dim
        self.velocity_net = nn.Sequential(*create_mlp(input_dim, self.chunk_dim, self.net_arch, self.activation_fn))
        half = self.time_embedding_dim // 2
        # log-spaced frequencies, 1 to 100 rad per unit of tau: a buffer, so it moves with .to(); like fixed_noise it is
        # not in the state dict, being rebuilt from the constructor parameters
        self.register_buffer("time_frequencies", th.logspace(0.0, 2.0, half), persistent=False)
        if self.noise_seed is None:
            fixed_noise = th.zeros(self.chunk_dim)
        else:
            fixed_noise = th.randn(self.chunk_dim, generator=th.Generator().manual_seed(self.noise_seed))
        self.register_buffer("fixed_noise", fixed_noise, persistent=False)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_integration_steps=self.n_integration_steps,
            time_embedding_dim=self.time_embedding_dim,
            noise_seed=self.noise_seed,
        )
        return data

    def _embed_time(self, tau: th.Tensor) -> th.Tensor:
        angles = tau[:, None] * self.time_frequencies[None, :]
        return th.cat([th.sin(angles), th.cos(angles)], dim=1)

    def velocity(self, features: th.Tensor, indicators: th.Tensor, noisy_chunks: th.Tensor, tau: th.Tensor) -> th.Tensor:
        """
        The velocity field, shape (batch, action_chunk * action_dim).

        :param features: extracted observation features.
        :param indicators: indicator tokens, shape (batch,).
        :param noisy_chunks: flattened chunks on their way from noise, shape (batch, action_chunk * action_dim).
        :param tau: flow times in [0, 1], shape (batch,).
        """
        inputs = [features, self.indicator_embedding(indicators), noisy_chunks, self._embed_time(tau)]
        return self.velocity_net(th.cat(inputs, dim=1))

    def imitation_loss(
        self, observations: PyTorchObs, action_chunks: th.Tensor, valid: th.Tensor, indicators: th.Tensor
    ) -> th.Tensor:
        """Flow-matching loss: squared error to the straight path's velocity, summed over the action dimensions."""
        features = self.extract_features(observations, self.features_extractor)
        batch = len(action_chunks)
        target_chunks = action_chunks.reshape(batch, -1)
        noise = th.randn_like(target_chunks)
        tau = th.rand(batch, device=target_chunks.device)
        noisy = (1 - tau[:, None]) * noise + tau[:, None] * target_chunks
        error = (self.velocity(features, indicators, noisy, tau) - (target_chunks - noise)) ** 2
        return self._mean_over_valid(error.reshape(batch, self.action_chunk, self.action_dim).sum(dim=-1), valid)

    def sample(
        self, observations: PyTorchObs, noise: th.Tensor, guidance: float | None = None, n_integration_steps: int | None = None
    ) -> th.Tensor:
        """
        Integrate the guided "positive" velocity field from ``noise``; returns flattened chunks.

        :param observations: a batch of observations.
        :param noise: starting points, shape (batch, action_chunk * action_dim).
        :param guidance: beta; default the policy's.
        :param n_integration_steps: Euler steps; default the policy's.
        """
        beta = self.guidance if guidance is None else check_guidance(guidance)
        n_steps = self.n_integration_steps if n_integration_steps is None else n_integration_steps
        check_int("n_integration_steps", n_steps)
        guided = beta != 1.0
        features = self.extract_features(observations, self.features_extractor)
        positive = th.full((len(noise),), INDICATOR_POSITIVE, dtype=th.long, device=noise.device)
        if guided:  # both halves of the guidance in one forward pass
            features = th.cat([features, features])
            indicators = th.cat([positive, th.full_like(positive, INDICATOR_DROPPED)])
        else:
            indicators = positive
        # The first layer, split by its inputs: the observation, indicator and flow-time terms are the same at every
        # Euler step of a sample, so they are computed once; each step multiplies only the moving chunk. This is
        # velocity() rearranged, and 1.5x faster for one observation on this project's CPU.
        first, rest = self.velocity_net[0], self.velocity_net[1:]
        context_dim = features.shape[1] + self.indicator_embedding_dim
        weight_chunk = first.weight[:, context_dim : context_dim + self.chunk_dim].T
        context = th.cat([features, self.indicator_embedding(indicators)], dim=1)
        context_term = th.addmm(first.bias, context, first.weight[:, :context_dim].T)
        taus = th.arange(n_steps, device=noise.device, dtype=noise.dtype) / n_steps
        time_terms = self._embed_time(taus) @ first.weight[:, context_dim + self.chunk_dim :].T
        chunks = noise
        for step in range(n_steps):
            hidden = th.addmm(context_term + time_terms[step], th.cat([chunks, chunks]) if guided else chunks, weight_chunk)
            velocity = rest(hidden)
            if guided:
                conditional, unconditional = velocity.chunk(2)
                velocity = unconditional + beta * (conditional - unconditional)
            chunks = chunks + velocity / n_steps
        return chunks

    def predict_chunk(self, observations: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        batch = len(observations)
        noise = self.fixed_noise.expand(batch, -1) if deterministic else th.randn(batch, self.chunk_dim, device=self.device)
        if not deterministic and self.noise_scale != 1.0:
            noise = noise * self.noise_scale  # a flow's temperature: its start noise, narrowed
        return self.sample(observations, noise).reshape(batch, self.action_chunk, self.action_dim)


# The Gaussian actor's name before version 0.2, kept for one release: zips saved then name this class.
AdvantageConditionedPolicy = GaussianActorPolicy
