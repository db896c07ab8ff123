"""The value ensemble: M distributional critics over steps-to-success, evaluated in one batched forward."""

from __future__ import annotations

import math

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_recap.common.utils import check_bool, check_choice, check_int, check_net_arch, check_number
from sb3_recap.recap import request_kernel

DEFAULT_CRITIC_NET_ARCH = (128, 128)
VALUE_TRAINING_DATA = ("all", "success")
# RECAP's critic_kwargs, each key with its default
CRITIC_SETTINGS = {
    "critic_learning_rate": 3e-4,
    "critic_gradient_steps": 300,
    "n_critics": 5,
    "n_bins": 201,
    "critic_net_arch": None,
    "critic_bootstrap": False,
    "critic_prior_scale": 0.0,
    "value_training_data": "all",
}


def check_critic_settings(settings: dict) -> dict:
    """
    RECAP's ``critic_kwargs`` (all of :data:`CRITIC_SETTINGS`), checked, as the model keeps them.

    - ``critic_learning_rate``: value-ensemble learning rate.
    - ``critic_gradient_steps``: value-ensemble minibatch steps per iteration.
    - ``n_critics``: ensemble size M.
    - ``n_bins``: value bins on [-1, 0].
    - ``critic_net_arch``: hidden layers of each critic.
    - ``critic_bootstrap``: each critic weighs each episode by its own fixed Poisson(1) draw (bootstrapped DQN), so
      that the members' disagreement, the novelty, comes from the data as well as from their initialisations.
    - ``critic_prior_scale``: beta >= 0 of randomized prior functions (Osband et al. 2018): each critic's logits add
      beta times those of its own fixed random network; 0: none (the collection's scores then stay in numpy).
    - ``value_training_data``: fit the value ensemble on ``"all"`` episodes or on ``"success"``-ful ones only.
    """
    check_number("critic_learning_rate", settings["critic_learning_rate"], low=0, low_open=True)
    check_int("critic_gradient_steps", settings["critic_gradient_steps"], minimum=0)
    check_int("n_critics", settings["n_critics"])
    check_int("n_bins", settings["n_bins"], minimum=2)
    check_net_arch("critic_net_arch", settings["critic_net_arch"])
    check_bool("critic_bootstrap", settings["critic_bootstrap"])
    check_number("critic_prior_scale", settings["critic_prior_scale"], low=0)
    check_choice("value_training_data", settings["value_training_data"], VALUE_TRAINING_DATA)
    net_arch = settings["critic_net_arch"]
    return {
        **settings,
        "critic_net_arch": list(DEFAULT_CRITIC_NET_ARCH if net_arch is None else net_arch),
        "critic_bootstrap": bool(settings["critic_bootstrap"]),
        "critic_prior_scale": float(settings["critic_prior_scale"]),
    }


class ValueEnsemble(nn.Module):
    """
    ``n_critics`` distributional value functions of the normalised step-count return (bins on [-1, 0]).

    The members share no weights: each layer's weights are stacked as (M, in, out) tensors, each slice initialised
    independently like ``nn.Linear``, and all members run in one batched matrix product per layer instead of a
    Python loop. Trained with cross-entropy against the two-hot projection of the Monte Carlo target.

    :param observation_dim: size of a flat observation.
    :param n_critics: ensemble size M >= 1.
    :param n_bins: number of value bins on [-1, 0] (201 as in pi*0.6).
    :param net_arch: hidden layer sizes of each member.
    :param activation_fn: activation between layers.
    :param learning_rate: Adam learning rate.
    :param bootstrap: each member weighs each episode (each sample, where :meth:`fit` is given no episodes) by its
        own Poisson(1) draw, made once and kept as the data grows (bootstrapped DQN's masks), so that members
        disagree where few episodes go, not only by initialisation. The draws follow a seed saved with the ensemble.
    :param prior_scale: beta of randomized prior functions (Osband et al. 2018): each member's logits add beta times
        those of its own fixed, untrained random network of the same shape; 0: none.
    """

    def __init__(
        self,
        observation_dim: int,
        n_critics: int = 5,
        n_bins: int = 201,
        net_arch: list[int] | tuple[int, ...] = DEFAULT_CRITIC_NET_ARCH,
        activation_fn: type[nn.Module] = nn.ReLU,
        learning_rate: float = 3e-4,
        bootstrap: bool = False,
        prior_scale: float = 0.0,
    ):
        super().__init__()
        check_int("n_critics", n_critics)
        check_int("n_bins", n_bins, minimum=2)
        if isinstance(prior_scale, bool) or not isinstance(prior_scale, (int, float)) or not 0 <= prior_scale < np.inf:
            raise ValueError(f"prior_scale must be a finite number >= 0, got {prior_scale!r}")
        self.bootstrap = bool(bootstrap)
        self.prior_scale = float(prior_scale)
        self.observation_dim = int(observation_dim)
        self.n_critics = int(n_critics)
        self.n_bins = int(n_bins)
        sizes = [self.observation_dim, *net_arch, self.n_bins]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            weight, bias = self._initial_layer(fan_in, fan_out)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))
            if self.prior_scale > 0:  # the fixed prior networks: buffers, saved with the ensemble, never trained
                prior_weight, prior_bias = self._initial_layer(fan_in, fan_out)
                self.register_buffer(f"prior_weight_{layer}", prior_weight)
                self.register_buffer(f"prior_bias_{layer}", prior_bias)
        if self.bootstrap:  # drawn from torch's generator, as the weights are, so th.manual_seed fixes both
            self.register_buffer("bootstrap_seed", th.randint(0, 2**62, ()))
        self._bootstrap_table: np.ndarray | None = None
        self.activation = activation_fn()
        # the compiled forward knows ReLU and no priors; read on every collection step, so decided once here
        self._kernel_applies = isinstance(self.activation, nn.ReLU) and self.prior_scale == 0
        self.register_buffer("bin_values", th.linspace(-1.0, 0.0, self.n_bins))
        self._numpy_weights: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray] | None = None
        self.optimizer = th.optim.Adam(self.parameters(), lr=learning_rate)

    @property
    def device(self) -> th.device:
        return self.bin_values.device

    def _initial_layer(self, fan_in: int, fan_out: int) -> tuple[th.Tensor, th.Tensor]:
        """A layer's stacked (M, in, out) weights and (M, 1, out) biases, nn.Linear's initialisation drawn per member."""
        weight = th.empty(self.n_critics, fan_in, fan_out)
        bias = th.empty(self.n_critics, 1, fan_out)
        bound = 1.0 / math.sqrt(fan_in)
        for member in range(self.n_critics):
            nn.init.kaiming_uniform_(weight[member].T, a=math.sqrt(5))
            nn.init.uniform_(bias[member], -bound, bound)
        return weight, bias

    def _members_forward(self, observations: th.Tensor, layers: list[tuple[th.Tensor, th.Tensor]]) -> th.Tensor:
        hidden = observations.unsqueeze(0).expand(self.n_critics, -1, -1)
        for index, (weight, bias) in enumerate(layers):
            hidden = th.baddbmm(bias, hidden, weight)
            if index < len(layers) - 1:
                hidden = self.activation(hidden)
        return hidden

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Logits of every member, shape (M, batch, n_bins), from observations of shape (batch, observation_dim)."""
        logits = self._members_forward(observations, list(zip(self.weights, self.biases, strict=True)))
        if self.prior_scale > 0:
            prior = [(getattr(self, f"prior_weight_{i}"), getattr(self, f"prior_bias_{i}")) for i in range(len(self.weights))]
            logits = logits + self.prior_scale * self._members_forward(observations, prior)
        return logits

    def member_values(self, observations: th.Tensor) -> th.Tensor:
        """Expected normalised value of every member, shape (M, batch)."""
        return th.softmax(self.forward(observations), dim=-1) @ self.bin_values

    def variance_numpy(self, observations: np.ndarray) -> np.ndarray:
        """``u(s) = Var_i V_i(s)`` of a few observations: :meth:`request_scores_numpy`'s novelty."""
        return self.request_scores_numpy(observations)[0]

    def request_scores_numpy(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        What the request signals read from a few observations, numpy arrays in and out: the collection step's hot
        path, where torch's per-operation overhead is several times the arithmetic. With ReLU and no priors it is one
        compiled call (:func:`~sb3_recap.recap.request_kernel.request_scores`) on a float32 copy of the weights, made
        once after each change (``fit``, ``load_state_dict``); otherwise it is :meth:`values_and_risk`.

        - novelty ``u(s) = Var_i V_i(s)``, equal to :meth:`values`' variance up to float32 rounding;
        - risk: the members' mean probability of the lowest bin, :meth:`failure_probability`;
        - the value ``mean_i V_i(s)``, :meth:`values`' mean (the progress signal follows it along an episode).

        :param observations: shape (n, observation_dim).
        :return: ``(novelty, risk, value)``, each shape (n,).
        """
        if not self._kernel_applies:
            mean, variance, _, risk = self.values_and_risk(observations)
            return variance, risk, mean
        layers = self._numpy_weights
        if layers is None:
            layers = self._numpy_weights = self._numpy_layers()
        # an env's float64 observations go in as they are (the kernel rounds them), anything else as float32
        if not isinstance(observations, np.ndarray) or observations.dtype != np.float64:
            observations = np.ascontiguousarray(observations, dtype=np.float32)
        if observations.ndim != 2 or observations.shape[1] != self.observation_dim:
            raise ValueError(f"expected observations of shape (n, {self.observation_dim}), got shape {observations.shape}")
        return request_kernel.request_scores(observations, *layers)

    def _numpy_layers(self) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray]:
        """
        For the kernel: every layer's float32 weights, transposed to (M, out, in), and biases (M, 1, out), and the bin
        values. Copies: the kernel must not see the weights change under it.
        """

        def snapshot(tensor: th.Tensor) -> np.ndarray:
            return tensor.detach().cpu().numpy().astype(np.float32, order="C", copy=True)

        weights = tuple(snapshot(weight.transpose(1, 2)) for weight in self.weights)
        return weights, tuple(map(snapshot, self.biases)), snapshot(self.bin_values)

    def failure_probability(self, observations: np.ndarray | th.Tensor, batch_size: int = 65_536) -> np.ndarray:
        """
        The members' mean probability of the lowest bin (normalised return -1), without gradients: with RECAP's
        ``failure_cost`` of a whole time limit every failed step's target is there, so this is the value's own
        reading of "this episode fails from here" (ThriftyDAgger's risk, native to a distributional value).

        :param observations: shape (n, observation_dim) or (observation_dim,).
        :param batch_size: largest batch evaluated at once.
        :return: shape (n,).
        """
        return self.values_and_risk(observations, batch_size)[3]

    def bootstrap_weights(self, groups: np.ndarray) -> np.ndarray:
        """
        Each member's fixed Poisson(1) weight of each group (episode) id, shape (M, len(groups)). An id gets the same
        weights on every call, however many ids the data has grown to: the draws come in id order from the saved seed.

        :param groups: integer ids >= 0.
        """
        if not self.bootstrap:
            raise ValueError("bootstrap_weights needs an ensemble made with bootstrap=True")
        needed = int(groups.max()) + 1 if len(groups) else 0
        if self._bootstrap_table is None or self._bootstrap_table.shape[1] < needed:
            # grown geometrically, so that a growing buffer redraws the table only a logarithmic number of times
            size = max(needed, 2 * (0 if self._bootstrap_table is None else self._bootstrap_table.shape[1]), 1024)
            draws = np.random.default_rng(int(self.bootstrap_seed)).poisson(1.0, size=(size, self.n_critics))
            self._bootstrap_table = np.ascontiguousarray(draws.T, dtype=np.float32)
        return self._bootstrap_table[:, groups]

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):  # noqa: D102 (nn.Module's)
        self._numpy_weights = None
        self._bootstrap_table = None
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def two_hot(self, targets: th.Tensor) -> th.Tensor:
        """Project scalar targets in [-1, 0] onto the two neighbouring bins, shape (batch, n_bins)."""
        position = (targets.clamp(-1.0, 0.0) + 1.0) * (self.n_bins - 1)
        lower = position.floor().long().clamp(max=self.n_bins - 2)
        upper_weight = position - lower
        distribution = th.zeros(len(targets), self.n_bins, device=targets.device)
        distribution.scatter_(1, lower[:, None], (1.0 - upper_weight)[:, None])
        distribution.scatter_add_(1, (lower + 1)[:, None], upper_weight[:, None])
        return distribution

    def loss(self, observations: th.Tensor, targets: th.Tensor, sample_weights: th.Tensor | None = None) -> th.Tensor:
        """
        Cross-entropy of every member against the two-hot targets, summed over members, mean over the batch.

        :param sample_weights: per-member weights of the samples, shape (M, batch) (the bootstrap's); None: ones.
        """
        log_probs = F.log_softmax(self.forward(observations), dim=-1)
        cross_entropy = -(log_probs * self.two_hot(targets).unsqueeze(0)).sum(-1)
        if sample_weights is not None:
            cross_entropy = cross_entropy * sample_weights
        return cross_entropy.mean(-1).sum()

    def _as_tensor(self, observations: np.ndarray | th.Tensor) -> th.Tensor:
        observations = th.as_tensor(observations, dtype=th.float32, device=self.device)
        if observations.ndim == 1:
            observations = observations.unsqueeze(0)
        if observations.ndim != 2 or observations.shape[1] != self.observation_dim:
            raise ValueError(
                f"the value ensemble takes observations of shape (n, {self.observation_dim}), got {tuple(observations.shape)}"
            )
        return observations

    def values(self, observations: np.ndarray | th.Tensor, batch_size: int = 65_536) -> tuple[np.ndarray, ...]:
        """
        Normalised values of observations, without gradients.

        :param observations: shape (n, observation_dim) or (observation_dim,).
        :param batch_size: largest batch evaluated at once.
        :return: ``(mean, variance, per_member)``: mean and variance over members (population variance,
            ``u(s) = Var_i V_i(s)``), each shape (n,), and the members' values of shape (M, n).
        """
        return self.values_and_risk(observations, batch_size)[:3]

    @th.no_grad()
    def values_and_risk(self, observations: np.ndarray | th.Tensor, batch_size: int = 65_536) -> tuple[np.ndarray, ...]:
        """
        :meth:`values` and :meth:`failure_probability` from one forward of the ensemble.

        :return: ``(mean, variance, per_member, risk)``.
        """
        observations = self._as_tensor(observations)
        members, risks = [], []
        for chunk in th.split(observations, batch_size):
            probabilities = th.softmax(self.forward(chunk), dim=-1)
            members.append(probabilities @ self.bin_values)
            risks.append(probabilities[..., 0].mean(dim=0))
        if not members:
            members, risks = [th.zeros(self.n_critics, 0, device=self.device)], [th.zeros(0, device=self.device)]
        members, risk = th.cat(members, dim=1).cpu().numpy(), th.cat(risks).cpu().numpy()
        return members.mean(axis=0), members.var(axis=0), members, risk

    def fit(
        self,
        observations: np.ndarray,
        targets: np.ndarray,
        gradient_steps: int,
        batch_size: int,
        generator: np.random.Generator,
        episodes: np.ndarray | None = None,
    ) -> float:
        """
        Train all members on (observation, normalised return) pairs for a number of minibatch steps.

        Every member sees the same minibatches: their diversity comes from their initialisations, as in the method,
        and with ``bootstrap`` from each member's own fixed weights of the episodes (:meth:`bootstrap_weights`).

        :param episodes: with ``bootstrap``, each sample's episode id (``EpisodeBuffer.episode_index``), shape (n,);
            None: each sample is its own episode, its id its position.
        :return: mean loss per member over the steps.
        """
        if len(observations) == 0:
            raise ValueError("cannot fit the value ensemble on an empty buffer")
        if episodes is not None:
            episodes = np.asarray(episodes)
            if episodes.shape != (len(observations),) or not np.issubdtype(episodes.dtype, np.integer) or episodes.min() < 0:
                raise ValueError(
                    f"episodes must be one integer id >= 0 per observation, shape ({len(observations)},); "
                    f"got shape {episodes.shape}, dtype {episodes.dtype}"
                )
        sample_weights = None
        if self.bootstrap:
            groups = np.arange(len(observations)) if episodes is None else episodes
            sample_weights = th.as_tensor(self.bootstrap_weights(groups), device=self.device)
        observations_t = self._as_tensor(observations)
        targets_t = th.as_tensor(targets, dtype=th.float32, device=self.device)
        losses = []
        self.train()
        for _ in range(gradient_steps):
            batch = th.as_tensor(generator.integers(0, len(observations_t), size=batch_size), device=self.device)
            weights = None if sample_weights is None else sample_weights[:, batch]
            loss = self.loss(observations_t[batch], targets_t[batch], weights)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
        self.eval()
        self._numpy_weights = None
        return float(np.mean(losses)) / self.n_critics if losses else float("nan")
