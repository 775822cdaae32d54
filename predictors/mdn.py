"""Mixture density network predictor (paper section IV-B), in PyTorch.

An MLP maps the state at one instant (:data:`predictors.features.MDN_STATE_FEATURES`: gaps,
speeds, host lateral position, distance to the ramp end, current accelerations; standardised)
to a mixture of ``n_components`` bivariate Gaussians over the **joint** actions
``(a_host, a_target)`` (standardised), with full 2x2 covariances (two scales and a correlation
per component).

Actions live on a coarse time grid: the horizon is cut into blocks of ``block_steps`` steps
(0.5 s by default) and the action of a block is each vehicle's mean acceleration over it (its
speed change divided by the block's duration), taken from the state at the block's start. The
network is trained by maximum likelihood on the blocks along the logged futures of the training
samples (host along its logged future, target along its real future, front extrapolated at
constant speed), exactly the blocks it scores at inference.

For a query and prototype ``j``, the states at the block starts along the prototype (with the
host plan and the extrapolated front) are fed to the network and the log-likelihoods of the
prototype's block actions are summed over the horizon (the product of the likelihoods);
dividing by ``temperature`` and normalising over the M prototypes gives ``P_j``.

``n_nets`` networks with different seeds are trained and their log-likelihoods averaged (a
geometric mean of their densities): on the simulator's data a single small network's ranking
of the prototypes varies strongly with its seed, the average is much more stable.

Training and inference run on CPU in float32 with a fixed seed (deterministic for a given
thread count); the per-block log-likelihoods are summed in float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import Role
from merge_env.samples import QueryBatch, SampleBatch, split_by_case
from predictors.base import (
    ArraySpec,
    ReactionPredictor,
    bounded_count,
    fit_temperature,
    header_number,
    positive_number,
)
from predictors.features import (
    MDN_STATE_FEATURES,
    front_extrapolation,
    host_kinematics,
    state_features,
)

__all__ = ["MDNPredictor", "block_rollout", "rollout_states"]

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


def block_starts(horizon_steps: int, block_steps: int) -> NDArray[np.int64]:
    """First step of each block: ``0, L, 2L, ...`` below the horizon (the last may be shorter)."""
    return np.arange(0, int(horizon_steps), int(block_steps), dtype=np.int64)


def block_rollout(
    queries: QueryBatch,
    target_x: NDArray[np.float64],
    target_v: NDArray[np.float64],
    target_a: NDArray[np.float64],
    block_steps: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """MDN states and joint block actions along C candidate target futures.

    The horizon is cut into blocks of ``block_steps`` steps (the last one shorter when the
    horizon is not a multiple). The action of a block is each vehicle's mean acceleration over
    it, ``(v_end - v_start) / duration`` (the speed change actually performed).

    Args:
        queries: the N queries (host plan, history, dims).
        target_x, target_v, target_a: ``(N, C, T)`` candidate target futures.
        block_steps: steps per block (1: every step's acceleration).

    Returns:
        ``states (N, C, B, 9)`` at the block starts (the first is now) and ``actions
        (N, C, B, 2)`` ``(a_host, a_target)`` [m/s^2], ``B = ceil(T / block_steps)``.
    """
    states, _ = rollout_states(queries, target_x, target_v, target_a)
    t = target_x.shape[-1]
    starts = block_starts(t, block_steps)
    ends = np.minimum(starts + int(block_steps), t)
    _, _, hv, _ = host_kinematics(queries)
    cur = queries.history[:, :, -1]
    hv = np.concatenate([cur[:, _H, 2, None], hv], axis=-1)[:, None]  # (N, 1, T+1), step 0 = now
    tv = np.concatenate([np.broadcast_to(cur[:, None, _T, 2, None], (*target_v.shape[:2], 1)), target_v], -1)
    dur = (ends - starts) * queries.dt
    a_h = (hv[..., ends] - hv[..., starts]) / dur
    a_t = (tv[..., ends] - tv[..., starts]) / dur
    return states[:, :, starts], np.stack(np.broadcast_arrays(a_h, a_t), axis=-1)


_ACTIVATIONS = ("tanh", "relu", "silu")


def _build_net(n_in: int, hidden: tuple[int, ...], n_comp: int, activation: str = "tanh") -> Any:
    # imported here: torch loads only where a network is built or run (`import predictors` stays light)
    import torch.nn as nn

    act = {"tanh": nn.Tanh, "relu": nn.ReLU, "silu": nn.SiLU}[activation]
    layers: list[Any] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), act()]
        width = h
    layers.append(nn.Linear(width, n_comp * 6))
    return nn.Sequential(*layers)


def mixture_log_lik(out: Any, y: Any, n_comp: int) -> Any:
    """Log-likelihood ``(...,)`` of 2-D targets ``y (..., 2)`` under the network output."""
    # imported here: torch loads only where a network is built or run (`import predictors` stays light)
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


PARAM_BOUNDS: dict[str, int] = {"n_components": 64, "n_epochs": 100_000, "batch_size": 1_000_000,
                                "block_steps": 1_000, "n_nets": 64}
"""Upper bound of each count hyperparameter (memory and time grow with them)."""
MAX_WIDTH = 4096
"""Widest hidden layer (``hidden=[40000, 40000]`` would be 1.6e9 weights)."""
MAX_LAYERS = 16
"""Most hidden layers."""
MAX_LR = 10.0
"""Largest learning rate (Adam's steps are about ``lr``; larger ones only give NaN)."""


class MDNPredictor(ReactionPredictor):
    """Mixture density network over joint (host, target) actions; P_j from prototype likelihoods.

    Args:
        n_components: Gaussian components of the mixture.
        hidden: widths of the hidden layers.
        activation: hidden-layer activation, ``"tanh"``, ``"relu"`` or ``"silu"``.
        n_epochs: training epochs (few: the small networks overfit the ~130 training cases'
            drivers with more).
        batch_size: minibatch size.
        lr: Adam learning rate (cosine-annealed to 0 over the epochs).
        weight_decay: Adam weight decay.
        block_steps: steps per action block (the actions are the mean accelerations over
            blocks of ``block_steps * dt``; 1 = every step).
        n_nets: networks trained with different seeds; their log-likelihoods are averaged.
        include_accelerations: whether the state includes the current accelerations of host
            and target (the last two :data:`MDN_STATE_FEATURES`); without them the network
            models the actions given positions and speeds only (far less accurate).
        temperature: the summed log-likelihoods are divided by this before normalising (1 = the
            paper's product of likelihoods). ``"auto"`` holds out ``validation_fraction`` of the
            training cases, trains the networks on the rest and fits the temperature by
            maximum likelihood of the held-out ground-truth patterns (the product over
            correlated blocks is otherwise over-confident).
        validation_fraction: fraction of training cases held out when ``temperature="auto"``.
        random_state: seed of initialisation and shuffling (network ``e`` of the ensemble uses
            ``random_state * 1000 + e``).

    Attributes:
        state_dicts_: per network, its weights (name -> float32 array).
        x_mean_, x_scale_: state standardisation; ``y_mean_, y_scale_``: ``(2,)``
            action standardisation.
        train_loss_: final epoch's mean negative log-likelihood (standardised actions), averaged
            over the networks.
        temperature_: the temperature used.
    """

    kind = "mdn"

    def __init__(
        self,
        n_components: int = 3,
        hidden: tuple[int, ...] = (32, 32),
        activation: str = "tanh",
        n_epochs: int = 15,
        batch_size: int = 512,
        lr: float = 3e-3,
        weight_decay: float = 0.0,
        block_steps: int = 5,
        n_nets: int = 5,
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
        self.block_steps = block_steps
        self.n_nets = n_nets
        self.include_accelerations = include_accelerations
        self.temperature = temperature
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    def _validate_params(self) -> None:
        for name, hi in PARAM_BOUNDS.items():
            bounded_count(getattr(self, name), f"MDNPredictor.{name}", hi)
        if not isinstance(self.hidden, (tuple, list)) or not 1 <= len(self.hidden) <= MAX_LAYERS:
            raise ValueError(f"MDNPredictor.hidden: 1 to {MAX_LAYERS} layer widths, got {self.hidden!r}")
        for h in self.hidden:
            bounded_count(h, "MDNPredictor.hidden", MAX_WIDTH)
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"MDNPredictor.activation: one of {_ACTIVATIONS}, got {self.activation!r}")
        lr = positive_number(self.lr, "MDNPredictor.lr")
        if lr > MAX_LR:
            raise ValueError(f"MDNPredictor.lr: must be at most {MAX_LR:g}, got {self.lr!r}")
        wd = header_number(self.weight_decay, "MDNPredictor.weight_decay")
        if not 0 <= wd <= 1:
            raise ValueError(f"MDNPredictor.weight_decay: must lie in [0, 1], got {self.weight_decay!r}")
        if self.temperature != "auto":
            positive_number(self.temperature, "MDNPredictor.temperature ('auto' or a number)")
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

    def _blocks(self, q: QueryBatch, x: Any, v: Any, a: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        states, actions = block_rollout(q, x, v, a, int(self.block_steps))
        return states[..., : self._n_inputs()], actions

    def _fit_network(self, train: SampleBatch) -> None:
        # imported here: torch loads only where a network is built or run (`import predictors` stays light)
        import torch

        fut = train.target_future[:, None]
        states, actions = self._blocks(train.queries, fut[..., 0], fut[..., 2], fut[..., 3])
        x = states.reshape(-1, states.shape[-1])
        y = actions.reshape(-1, 2)
        self.x_mean_, self.y_mean_ = x.mean(0), y.mean(0)
        self.x_scale_ = np.where(x.std(0) > 1e-9, x.std(0), 1.0)
        self.y_scale_ = np.where(y.std(0) > 1e-9, y.std(0), 1.0)
        xt = torch.as_tensor((x - self.x_mean_) / self.x_scale_, dtype=torch.float32)
        yt = torch.as_tensor((y - self.y_mean_) / self.y_scale_, dtype=torch.float32)
        n_comp = int(self.n_components)
        hidden = tuple(int(h) for h in self.hidden)
        bs = int(self.batch_size)
        self.state_dicts_: list[dict[str, NDArray[np.float32]]] = []
        losses = []
        for e in range(int(self.n_nets)):
            seed = int(self.random_state) * 1000 + e
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                net = _build_net(xt.shape[1], hidden, n_comp, self.activation)
            gen = torch.Generator().manual_seed(seed)
            opt = torch.optim.Adam(net.parameters(), lr=float(self.lr), weight_decay=float(self.weight_decay))
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=int(self.n_epochs))
            loss_val = float("nan")
            for _ in range(int(self.n_epochs)):
                perm = torch.randperm(xt.shape[0], generator=gen)
                total, count = 0.0, 0
                for i in range(0, xt.shape[0], bs):
                    idx = perm[i : i + bs]
                    loss = -mixture_log_lik(net(xt[idx]), yt[idx], n_comp).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * len(idx)
                    count += len(idx)
                sched.step()
                loss_val = total / count
            losses.append(loss_val)
            self.state_dicts_.append({k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()})
        self.train_loss_ = float(np.mean(losses))
        self._net_cache = None

    def _n_inputs(self) -> int:
        return len(MDN_STATE_FEATURES) - (0 if self.include_accelerations else 2)

    def _networks(self) -> list[Any]:
        # imported here: torch loads only where a network is built or run (`import predictors` stays light)
        import torch

        nets = getattr(self, "_net_cache", None)
        if nets is None:
            nets = []
            for sd in self.state_dicts_:
                net = _build_net(self._n_inputs(), tuple(int(h) for h in self.hidden), int(self.n_components), self.activation)
                net.load_state_dict({k: torch.as_tensor(v) for k, v in sd.items()})  # checks names and shapes
                nets.append(net.float().eval())
            self._net_cache = nets
        return nets

    def log_likelihoods(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Summed log-likelihood of each prototype's joint block actions over the horizon,
        ``(N, M)`` (averaged over the networks)."""
        self._check_queries(queries)
        return self._log_likelihoods(queries)

    def _log_likelihoods(self, queries: QueryBatch) -> NDArray[np.float64]:
        # imported here: torch loads only where a network is built or run (`import predictors` stays light)
        import torch

        states, actions = self._blocks(queries, queries.prototypes, queries.proto_v, queries.proto_a)
        xs = (states - self.x_mean_) / self.x_scale_
        ys = (actions - self.y_mean_) / self.y_scale_
        n_comp = int(self.n_components)
        total = np.zeros(actions.shape[:-1])
        with torch.inference_mode():
            xt = torch.as_tensor(xs.reshape(-1, xs.shape[-1]), dtype=torch.float32)
            yt = torch.as_tensor(ys.reshape(-1, 2), dtype=torch.float32)
            nets = self._networks()
            for net in nets:
                ll = mixture_log_lik(net(xt), yt, n_comp).numpy().astype(np.float64)
                total += ll.reshape(actions.shape[:-1])
        ll = total / len(nets) - np.log(self.y_scale_).sum()
        return ll.sum(axis=-1)

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        return self._log_likelihoods(queries) / self.temperature_

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        arrays = {f"net.{e}.{k}": v for e, sd in enumerate(self.state_dicts_) for k, v in sd.items()}
        arrays.update(x_mean=self.x_mean_, x_scale=self.x_scale_, y_mean=self.y_mean_, y_scale=self.y_scale_)
        return arrays, {"train_loss": self.train_loss_, "temperature": self.temperature_}

    def _state_spec(self, extra: dict[str, Any]) -> dict[str, ArraySpec]:
        n_in, hidden, n_nets = self._n_inputs(), [int(h) for h in self.hidden], int(self.n_nets)
        if n_nets * 2 * (len(hidden) + 1) > 10_000:
            raise ValueError(f"n_nets = {n_nets} and {len(hidden)} hidden layers: too many arrays")
        widths = [n_in, *hidden, int(self.n_components) * 6]
        f32 = (np.dtype("<f4"),)
        spec: dict[str, ArraySpec] = {}
        for e in range(n_nets):
            for i in range(len(widths) - 1):  # nn.Sequential: Linear layers at even indices
                spec[f"net.{e}.{2 * i}.weight"] = ArraySpec((widths[i + 1], widths[i]), f32)
                spec[f"net.{e}.{2 * i}.bias"] = ArraySpec((widths[i + 1],), f32)
        spec.update(
            x_mean=ArraySpec((n_in,)), x_scale=ArraySpec((n_in,), positive=True),
            y_mean=ArraySpec((2,)), y_scale=ArraySpec((2,), positive=True),
        )  # fmt: skip
        return spec

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        n_nets = int(self.n_nets)
        sds: list[dict[str, NDArray[np.float32]]] = [{} for _ in range(n_nets)]
        for key, v in arrays.items():
            if key.startswith("net."):
                e, _, name = key[4:].partition(".")
                sds[int(e)][name] = np.asarray(v, dtype=np.float32)
        self.state_dicts_ = sds
        self._net_cache = None
        self._networks()  # checks names and shapes (RuntimeError on a mismatch)
        for k in ("x_mean", "x_scale", "y_mean", "y_scale"):
            setattr(self, k + "_", np.asarray(arrays[k], dtype=np.float64))
        self.train_loss_ = header_number(extra["train_loss"], "train_loss", finite=False)
        self.temperature_ = positive_number(extra["temperature"], "temperature")
