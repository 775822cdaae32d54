"""Mixture density network predictor (paper section IV-B), in PyTorch.

An MLP maps the state at one step (:data:`predictors.features.MDN_STATE_FEATURES`: gaps, speeds,
host lateral position, distance to the ramp end, current accelerations; standardised) to a
mixture of ``n_components`` bivariate Gaussians over the **joint** next actions
``(a_host, a_target)`` (standardised), with full 2x2 covariances (two scales and a correlation
per component). It is trained by maximum likelihood on the states along the logged futures of
the training samples (host along its logged future, target along its real future, front
extrapolated at constant speed), every ``step_stride``-th step of the horizon.

For a query and prototype ``j``, the states along the prototype (with the host plan and the
extrapolated front) are fed to the network and the log-likelihoods of the prototype's actions
are summed over the horizon (the product of the likelihoods); dividing by ``temperature`` and
normalising over the M prototypes gives ``P_j``.

Training and inference run on CPU in float32 with a fixed seed (deterministic for a given
thread count); the per-step log-likelihoods are summed in float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import Role
from merge_env.samples import QueryBatch, SampleBatch, split_by_case
from predictors.base import ReactionPredictor, fit_temperature
from predictors.features import (
    MDN_STATE_FEATURES,
    front_extrapolation,
    host_kinematics,
    state_features,
)

__all__ = ["MDNPredictor", "rollout_states"]

_H, _T, _F = int(Role.HOST), int(Role.TARGET), int(Role.FRONT)


def rollout_states(
    queries: QueryBatch,
    target_x: NDArray[np.float64],
    target_v: NDArray[np.float64],
    target_a: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """MDN states and joint actions along C candidate target futures.

    Args:
        queries: the N queries (host plan, history, dims).
        target_x, target_v, target_a: ``(N, C, T)`` candidate target futures.

    Returns:
        ``states (N, C, T, 9)`` at steps ``0..T-1`` (step 0 is now) and ``actions (N, C, T, 2)``
        ``(a_host, a_target)`` at steps ``1..T`` [m/s^2].
    """
    n, c, t = target_x.shape
    hx, hy, hv, ha = host_kinematics(queries)
    fx, fv = front_extrapolation(queries)
    cur = queries.history[:, :, -1]  # (N, 3, 4)

    def seq(now: NDArray[np.float64], fut: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([now[..., None, :], fut], axis=-2)

    host = seq(cur[:, _H], np.stack([hx, hy, hv, ha], -1))[:, None]  # (N, 1, T+1, 4)
    front = seq(cur[:, _F], np.stack([fx, np.broadcast_to(cur[:, _F, None, 1], fx.shape), fv, np.zeros_like(fx)], -1))[:, None]
    ty = np.broadcast_to(cur[:, None, None, _T, 1], target_x.shape)
    tgt = seq(np.broadcast_to(cur[:, None, _T], (n, c, 4)), np.stack([target_x, ty, target_v, target_a], -1))
    states = state_features(
        host[:, :, :t], tgt[:, :, :t], front[:, :, :t], queries.dims[:, None, None],
        queries.merge_edge[:, None, None], queries.ramp_end[:, None, None],
    )  # fmt: skip
    actions = np.stack([np.broadcast_to(ha[:, None], target_a.shape), target_a], -1)
    return states, actions


_ACTIVATIONS = ("tanh", "relu", "silu")


def _build_net(n_in: int, hidden: tuple[int, ...], n_comp: int, activation: str = "tanh") -> Any:
    import torch.nn as nn

    act = {"tanh": nn.Tanh, "relu": nn.ReLU, "silu": nn.SiLU}[activation]
    layers: list[Any] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), act()]
        width = h
    layers.append(nn.Linear(width, n_comp * 6))
    return nn.Sequential(*layers)


def _mixture_log_lik(out: Any, y: Any, n_comp: int) -> Any:
    """Log-likelihood ``(...,)`` of 2-D targets ``y (..., 2)`` under the network output."""
    import torch

    out = out.reshape(*out.shape[:-1], n_comp, 6)
    logit, mu, log_s, rho = out[..., 0], out[..., 1:3], out[..., 3:5], torch.tanh(out[..., 5]) * 0.95
    log_s = log_s.clamp(-7.0, 5.0)
    z = (y.unsqueeze(-2) - mu) * torch.exp(-log_s)  # (..., C, 2)
    one_m = 1.0 - rho**2
    q = (z[..., 0] ** 2 + z[..., 1] ** 2 - 2.0 * rho * z[..., 0] * z[..., 1]) / one_m
    log_norm = -math.log(2.0 * math.pi) - log_s.sum(-1) - 0.5 * torch.log(one_m)
    comp = torch.log_softmax(logit, dim=-1) + log_norm - 0.5 * q
    return torch.logsumexp(comp, dim=-1)


class MDNPredictor(ReactionPredictor):
    """Mixture density network over joint (host, target) actions; P_j from prototype likelihoods.

    Args:
        n_components: Gaussian components of the mixture.
        hidden: widths of the hidden layers.
        activation: hidden-layer activation, ``"tanh"``, ``"relu"`` or ``"silu"``.
        n_epochs: training epochs.
        batch_size: minibatch size.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        step_stride: use every ``step_stride``-th horizon step of each training sample.
        include_accelerations: whether the state includes the current accelerations of host
            and target (the last two :data:`MDN_STATE_FEATURES`); without them the network
            models the actions given positions and speeds only.
        temperature: the summed log-likelihoods are divided by this before normalising (1 = the
            paper's product of likelihoods). ``"auto"`` holds out ``validation_fraction`` of the
            training cases, trains the network on the rest and fits the temperature by
            maximum likelihood of the held-out ground-truth patterns (the product over 30
            correlated steps is otherwise far too confident).
        validation_fraction: fraction of training cases held out when ``temperature="auto"``.
        random_state: seed of initialisation and shuffling.

    Attributes:
        state_dict_: the network weights (name -> float32 array).
        x_mean_, x_scale_: ``(9,)`` state standardisation; ``y_mean_, y_scale_``: ``(2,)``
            action standardisation.
        train_loss_: final epoch's mean negative log-likelihood (standardised actions).
        temperature_: the temperature used.
    """

    kind = "mdn"

    def __init__(
        self,
        n_components: int = 5,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "tanh",
        n_epochs: int = 30,
        batch_size: int = 512,
        lr: float = 3e-3,
        weight_decay: float = 0.0,
        step_stride: int = 3,
        include_accelerations: bool = True,
        temperature: float | str = "auto",
        validation_fraction: float = 0.2,
        random_state: int = 0,
    ) -> None:
        self.n_components = n_components
        self.hidden = hidden
        self.activation = activation
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.step_stride = step_stride
        self.include_accelerations = include_accelerations
        self.temperature = temperature
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    def _validate_params(self) -> None:
        for name in ("n_components", "n_epochs", "batch_size", "step_stride"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"MDNPredictor.{name}: must be >= 1, got {getattr(self, name)}")
        if not all(int(h) >= 1 for h in self.hidden):
            raise ValueError(f"MDNPredictor.hidden: positive widths, got {self.hidden}")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"MDNPredictor.activation: one of {_ACTIVATIONS}, got {self.activation!r}")
        if not float(self.lr) > 0:
            raise ValueError(f"MDNPredictor.lr: must be positive, got {self.lr}")
        if self.temperature != "auto" and not (isinstance(self.temperature, (int, float)) and self.temperature > 0):
            raise ValueError(f"MDNPredictor.temperature: 'auto' or positive, got {self.temperature!r}")
        if not 0 < float(self.validation_fraction) < 1:
            raise ValueError("MDNPredictor.validation_fraction: must lie in (0, 1)")

    def _fit(self, train: SampleBatch) -> None:
        if self.temperature != "auto":
            self._fit_network(train)
            self.temperature_ = float(self.temperature)
            return
        ids = np.unique(train.case_id)
        if ids.size < 2:
            self._fit_network(train)
            self.temperature_ = 1.0
            return
        tr, va = split_by_case(train.case_id, float(self.validation_fraction), int(self.random_state))
        self._fit_network(train.subset(tr))
        held = train.subset(va)
        self.temperature_ = fit_temperature(self._log_likelihoods(held.queries), held.gt)

    def _fit_network(self, train: SampleBatch) -> None:
        import torch

        q = train.queries
        fut = train.target_future[:, None]
        states, actions = rollout_states(q, fut[..., 0], fut[..., 2], fut[..., 3])
        states = states[..., : self._n_inputs()]
        sl = slice(None, None, int(self.step_stride))
        x = states[:, 0, sl].reshape(-1, states.shape[-1])
        y = actions[:, 0, sl].reshape(-1, 2)
        self.x_mean_, self.y_mean_ = x.mean(0), y.mean(0)
        self.x_scale_ = np.where(x.std(0) > 1e-9, x.std(0), 1.0)
        self.y_scale_ = np.where(y.std(0) > 1e-9, y.std(0), 1.0)
        xt = torch.as_tensor((x - self.x_mean_) / self.x_scale_, dtype=torch.float32)
        yt = torch.as_tensor((y - self.y_mean_) / self.y_scale_, dtype=torch.float32)
        n_comp = int(self.n_components)
        hidden = tuple(int(h) for h in self.hidden)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.random_state))
            net = _build_net(xt.shape[1], hidden, n_comp, self.activation)
        gen = torch.Generator().manual_seed(int(self.random_state))
        opt = torch.optim.Adam(net.parameters(), lr=float(self.lr), weight_decay=float(self.weight_decay))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=int(self.n_epochs))
        bs = int(self.batch_size)
        loss_val = float("nan")
        for _ in range(int(self.n_epochs)):
            perm = torch.randperm(xt.shape[0], generator=gen)
            total, count = 0.0, 0
            for i in range(0, xt.shape[0], bs):
                idx = perm[i : i + bs]
                loss = -_mixture_log_lik(net(xt[idx]), yt[idx], n_comp).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
                count += len(idx)
            sched.step()
            loss_val = total / count
        self.train_loss_ = loss_val
        self.state_dict_ = {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}
        self._net_cache = None

    def _n_inputs(self) -> int:
        return len(MDN_STATE_FEATURES) - (0 if self.include_accelerations else 2)

    def _network(self) -> Any:
        import torch

        net = getattr(self, "_net_cache", None)
        if net is None:
            net = _build_net(self._n_inputs(), tuple(int(h) for h in self.hidden), int(self.n_components), self.activation)
            net.load_state_dict({k: torch.as_tensor(v) for k, v in self.state_dict_.items()})
            net = net.float().eval()
            self._net_cache = net
        return net

    def log_likelihoods(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Summed log-likelihood of each prototype's joint actions over the horizon, ``(N, M)``."""
        self._check_queries(queries)
        return self._log_likelihoods(queries)

    def _log_likelihoods(self, queries: QueryBatch) -> NDArray[np.float64]:
        import torch

        states, actions = rollout_states(queries, queries.prototypes, queries.proto_v, queries.proto_a)
        states = states[..., : self._n_inputs()]
        xs = (states - self.x_mean_) / self.x_scale_
        ys = (actions - self.y_mean_) / self.y_scale_
        net = self._network()
        with torch.inference_mode():
            xt = torch.as_tensor(xs.reshape(-1, xs.shape[-1]), dtype=torch.float32)
            yt = torch.as_tensor(ys.reshape(-1, 2), dtype=torch.float32)
            ll = _mixture_log_lik(net(xt), yt, int(self.n_components)).numpy().astype(np.float64)
        ll = ll.reshape(actions.shape[:-1]) - np.log(self.y_scale_).sum()
        return ll.sum(axis=-1)

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        return self._log_likelihoods(queries) / self.temperature_

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        arrays = {f"net.{k}": v for k, v in self.state_dict_.items()}
        arrays.update(x_mean=self.x_mean_, x_scale=self.x_scale_, y_mean=self.y_mean_, y_scale=self.y_scale_)
        return arrays, {"train_loss": self.train_loss_, "temperature": self.temperature_}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        import torch

        sd = {k[4:]: np.asarray(v, dtype=np.float32) for k, v in arrays.items() if k.startswith("net.")}
        net = _build_net(self._n_inputs(), tuple(int(h) for h in self.hidden), int(self.n_components), self.activation)
        net.load_state_dict({k: torch.as_tensor(v) for k, v in sd.items()})  # checks names and shapes
        self.state_dict_ = sd
        for k in ("x_mean", "x_scale", "y_mean", "y_scale"):
            setattr(self, k + "_", np.asarray(arrays[k], dtype=np.float64))
        self.train_loss_ = float(extra["train_loss"])
        self.temperature_ = float(extra["temperature"])
        self._net_cache = None
