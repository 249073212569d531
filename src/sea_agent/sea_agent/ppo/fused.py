"""The fused PPO update: K runs' actors and critics as stacked weights, one batched matmul per layer, fused Adam.

API:

- ``fused_supported(ppo) -> str | None``: None when the fused path computes this config's update,
  else the reason it cannot (then the learner runs the TorchRL ``ClipPPOLoss`` path).
- ``native_bf16() -> bool``: this CPU multiplies bf16 natively (AVX-512 BF16 or AMX-BF16).
  ``matmul_dtype(ppo) -> torch.dtype``: what ``ppo.matmul_precision`` gives on this CPU; bf16 without
  native support falls back to fp32 and logs a warning once per process.
- ``RunData``: one run's batch as plain tensors (observations already normalised with the run's
  frozen statistics, so the networks' ``RunningObsNorm`` is not run inside the loop).
- ``FusedPPO(ppo, nets, optimizers)``: the 2K networks (K policy nets, K value nets of one shape)
  copied into stacked leaves ``[2K, in, out]`` (policies first), with the Adam state of each run's
  ``torch.optim.Adam`` (over ``policy_net.parameters() + value_net.parameters()``, the learner's
  order); the value net's one output is padded to the policy's two with a zero column, which gets a
  zero gradient and so stays zero under Adam.
    - ``update(data, lrs, kl_coeffs, generators) -> list[dict]``: GAE (TorchRL's
      ``vec_generalized_advantage_estimate``, what ``GAE`` calls), advantage standardisation, then
      ``num_epochs`` x minibatches; each step is one forward/backward of all K runs and one
      ``torch._fused_adam_`` call (per run when the runs' learning rates or step counts differ).
      Returns per run the means over its steps of loss_objective, loss_critic, loss_kl,
      loss_entropy, entropy, kl, approx_kl, clip_fraction, explained_variance, plus grad_steps.
      Raises ``FloatingPointError`` naming the run on a non-finite loss.
    - ``export()``: weights back into the networks and the Adam state back into the optimisers
      (torch's own state format: checkpoints do not change).
    - ``loss_terms(...)``: the per-run loss terms of one minibatch (the numeric test's entry).
    - ``bf16_layers``: the layers whose products ``step_grads`` computes in bf16 (empty in fp32).

Precision (``ppo.matmul_precision: bf16`` on a CPU with native bf16, tanh or relu): the products of
the hidden-to-hidden layers (forward, weight gradient, propagated gradient) run in bf16 with fp32
accumulation (oneDNN), their activations and propagated gradients stay bf16 between them, and bf16
copies of their weights and biases are refreshed after every Adam step. Fp32 stay: the master
weights, gradient buffers and Adam state, the first layer (5 inputs: its products are 2 % of a
hidden layer's), the output heads, the losses and their gradient (``_analytic``) and ``values``
(GAE's critic pass, ~3 % of an update). The dtype changes ride on ops that run anyway (the
activation writes the next layer's dtype, the activation-derivative product the previous layer's);
the weight gradient is a bf16 product copied into the fp32 buffer.

The maths is ``losses.SeaPPOLoss`` (ClipPPOLoss pieces + RLlib's KL penalty and value clip, the
policy mask), term for term; tests hold the two equal to float tolerance. Runs differ in weights,
Adam state, lr, KL coefficient, batch and shuffling generator; every other setting is shared.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value.functional import vec_generalized_advantage_estimate

from sea_agent.config import PPOConfig
from sea_agent.ppo.losses import standardize
from sea_agent.ppo.models import PolicyNet, ValueNet

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_ENTROPY_CONST = 0.5 + 0.5 * math.log(2 * math.pi)  # torch Normal.entropy: 0.5 + 0.5 log(2 pi) + log(scale)
_ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "elu": nn.functional.elu}
METRIC_KEYS = ("loss_objective", "loss_critic", "loss_kl", "loss_entropy", "entropy", "kl", "approx_kl",
               "clip_fraction", "explained_variance")
# Columns of the packed per-step table one epoch gathers at once (one index op instead of ten).
# The observation's columns come last: their number is the networks' input width.
_C_ACT, _C_LOGP, _C_LOC, _C_SCALE, _C_ADV, _C_TGT, _C_LEARN, _C_VALID, _C_OLDV, _C_OBS = range(10)
# CPU flags of a native bf16 dot product (x86). oneDNN's own check passes on CPUs that only emulate it.
_BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})

_log = logging.getLogger(__name__)
_bf16_fallback_logged = False  # the fallback warning is said once per process


def fused_supported(ppo: PPOConfig) -> str | None:
    """None if the fused update computes this config; else why not."""
    if ppo.value_clip_mode == "ppo2":
        return "value_clip_mode ppo2 (TorchRL's clipped value loss) is not fused"
    if ppo.activation not in _ACTIVATIONS:
        return f"activation {ppo.activation!r} is not fused"
    return None


@functools.cache
def _cpu_flags() -> frozenset[str]:
    """The x86 flags of /proc/cpuinfo's first CPU (empty where there is none)."""
    try:
        with Path("/proc/cpuinfo").open() as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def native_bf16() -> bool:
    """True when this CPU computes bf16 products natively: oneDNN's bf16 support plus AVX-512 BF16 or AMX-BF16.

    oneDNN's check alone also passes where bf16 is emulated: on an AVX2 AMD EPYC (torch 2.13) a
    [2, 128, 256] x [2, 256, 256] bmm took 29 ms in bf16 against 0.6 ms in fp32.
    """
    if not (torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()):
        return False
    return bool(_cpu_flags() & _BF16_FLAGS)


def matmul_dtype(ppo: PPOConfig) -> torch.dtype:
    """The dtype of the fused update's hidden-layer products: bf16 if asked for and native, else fp32."""
    global _bf16_fallback_logged
    if ppo.matmul_precision != "bf16":
        return torch.float32
    if native_bf16():
        return torch.bfloat16
    if not _bf16_fallback_logged:
        _bf16_fallback_logged = True
        _log.warning("ppo.matmul_precision bf16: this CPU has no native bf16 (AVX-512 BF16 or AMX); the fused "
                     "update runs in fp32")
    return torch.float32


@dataclass
class RunData:
    """One run's batch as flat tensors of n steps."""

    obs: torch.Tensor  # [n, D] normalised observation (the networks' input)
    next_obs: torch.Tensor  # [n, D] normalised next observation
    action: torch.Tensor  # [n] unclipped normalised sample
    log_prob: torch.Tensor  # [n] behaviour log-prob
    loc: torch.Tensor  # [n] behaviour Gaussian mean
    scale: torch.Tensor  # [n] behaviour Gaussian std
    reward: torch.Tensor  # [n]
    done: torch.Tensor  # [n] bool
    terminated: torch.Tensor  # [n] bool (GAE does not bootstrap past it)
    learn_mask: torch.Tensor  # [n] bool: the step enters the policy loss

    @property
    def n(self) -> int:
        return int(self.obs.shape[0])


def _linears(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


def _masked_mean(x: torch.Tensor, w: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """Per-run mean of x [K, B] over the bool mask w [K, B] (count [K] = its sums, >= 1)."""
    return torch.where(w, x, 0.0).sum(1) / count


class FusedPPO:
    """K runs' PPO update on stacked weights (see the module docstring)."""

    def __init__(self, ppo: PPOConfig, nets: Sequence[tuple[PolicyNet, ValueNet]],
                 optimizers: Sequence[torch.optim.Adam]) -> None:
        reason = fused_supported(ppo)
        if reason is not None:
            raise ValueError(reason)
        if not nets or len(nets) != len(optimizers):
            raise ValueError("one (policy, value) pair and one optimiser per run")
        self.ppo = ppo
        self.k = len(nets)
        self.nets = list(nets)
        self.optimizers = list(optimizers)
        self.act = _ACTIVATIONS[ppo.activation]
        layers = [(_linears(p.body), _linears(v.body)) for p, v in nets]
        depth = len(layers[0][0])
        self.out_dim = layers[0][0][-1].out_features  # 2: loc and log-std
        self.obs_dim = layers[0][0][0].in_features
        self.weights: list[torch.Tensor] = []  # [2K, in, out] per layer
        self.biases: list[torch.Tensor] = []  # [2K, 1, out] per layer
        with torch.no_grad():
            for i in range(depth):
                ws, bs = [], []
                for side in (0, 1):
                    for run in layers:
                        lin = run[side][i]
                        w, b = lin.weight.detach().t(), lin.bias.detach()
                        if i == depth - 1 and w.shape[1] < self.out_dim:  # the value head: pad to 2 outputs
                            w = torch.cat([w, w.new_zeros(w.shape[0], self.out_dim - w.shape[1])], 1)
                            b = torch.cat([b, b.new_zeros(self.out_dim - b.shape[0])])
                        ws.append(w)
                        bs.append(b.unsqueeze(0))
                self.weights.append(torch.stack(ws).contiguous().requires_grad_(True))
                self.biases.append(torch.stack(bs).contiguous().requires_grad_(True))
        self.leaves = [t for pair in zip(self.weights, self.biases, strict=True) for t in pair]
        for t in self.leaves:
            t.grad = torch.zeros_like(t)  # backward accumulates into these in place: views stay valid
        self._load_adam()
        # bf16: the hidden-to-hidden layers (not the first, not the heads); ELU runs through autograd, in fp32.
        low = matmul_dtype(ppo) if ppo.activation != "elu" else torch.float32
        self.bf16_layers = tuple(range(1, depth - 1)) if low == torch.bfloat16 else ()
        self.dtypes = [low if i in self.bf16_layers else torch.float32 for i in range(depth)]
        # The weights and biases the products read: the fp32 leaves, or bf16 copies refreshed per Adam step.
        self.mm_weights = [w.detach() if i not in self.bf16_layers else w.detach().to(low)
                           for i, w in enumerate(self.weights)]
        self.mm_biases = [b.detach() if i not in self.bf16_layers else b.detach().to(low)
                          for i, b in enumerate(self.biases)]
        self._grad_low = {i: torch.empty_like(self.mm_weights[i]) for i in self.bf16_layers}  # bf16 products
        net = nets[0][0]
        self.log_std_min = net.head.log_std_min
        self.log_std_max = net.head.log_std_max
        self.clip_low = math.log1p(-ppo.clip_epsilon)
        self.clip_high = math.log1p(ppo.clip_epsilon)
        self.ratio_low = 1.0 - ppo.clip_epsilon
        self.ratio_high = 1.0 + ppo.clip_epsilon

    # ---- the runs' views ---------------------------------------------------------------------------
    def _run_views(self, stacked: Sequence[torch.Tensor], k: int) -> list[torch.Tensor]:
        """Run k's parameters in the learner's order: policy layers (w, b)..., then value layers."""
        out = []
        for side in (k, self.k + k):
            for t in stacked:
                out.append(t[side])
        return out

    def _canonical(self, k: int) -> list[nn.Parameter]:
        p, v = self.nets[k]
        return list(p.parameters()) + list(v.parameters())

    def _load_adam(self) -> None:
        """exp_avg / exp_avg_sq / step of each run's torch Adam, stacked like the weights."""
        self.exp_avg = [torch.zeros_like(t) for t in self.leaves]
        self.exp_avg_sq = [torch.zeros_like(t) for t in self.leaves]
        self.steps = [torch.zeros((), dtype=torch.float32) for _ in range(self.k)]
        params_d = [t.detach() for t in self.leaves]
        self.param_views = [self._run_views(params_d, k) for k in range(self.k)]
        self.grad_views = [self._run_views([t.grad for t in self.leaves], k) for k in range(self.k)]
        self.avg_views = [self._run_views(self.exp_avg, k) for k in range(self.k)]
        self.sq_views = [self._run_views(self.exp_avg_sq, k) for k in range(self.k)]
        for k, opt in enumerate(self.optimizers):
            canon = self._canonical(k)
            states = [opt.state.get(p) for p in canon]
            if all(not s for s in states):
                continue  # a fresh optimiser: zeros, step 0
            with torch.no_grad():
                for view_a, view_s, p, s in zip(self.avg_views[k], self.sq_views[k], canon, states, strict=True):
                    self._into_view(view_a, s["exp_avg"], p)
                    self._into_view(view_s, s["exp_avg_sq"], p)
            self.steps[k].fill_(float(states[0]["step"]))

    @staticmethod
    def _into_view(view: torch.Tensor, value: torch.Tensor, param: torch.Tensor) -> None:
        """Copy a canonical-layout tensor (Linear weight [out, in] or bias [out]) into a stacked view."""
        if param.dim() == 2:
            view[:, : value.shape[0]].copy_(value.t())
        else:
            view[0, : value.shape[0]].copy_(value)

    @staticmethod
    def _from_view(view: torch.Tensor, param: torch.Tensor) -> torch.Tensor:
        if param.dim() == 2:
            return view[:, : param.shape[0]].t()
        return view[0, : param.shape[0]]

    def export(self) -> None:
        """Weights into the networks, Adam state into the optimisers (torch's format)."""
        with torch.no_grad():
            for k, opt in enumerate(self.optimizers):
                canon = self._canonical(k)
                for p, pv, av, sv in zip(canon, self.param_views[k], self.avg_views[k], self.sq_views[k],
                                         strict=True):
                    p.copy_(self._from_view(pv, p))
                    if float(self.steps[k]) > 0:
                        opt.state[p] = {"step": self.steps[k].clone(),
                                        "exp_avg": self._from_view(av, p).clone(),
                                        "exp_avg_sq": self._from_view(sv, p).clone()}

    def _refresh_bf16(self) -> None:
        """The bf16 copies of the bf16 layers' weights and biases, from the fp32 masters."""
        for i in self.bf16_layers:
            self.mm_weights[i].copy_(self.weights[i].detach())
            self.mm_biases[i].copy_(self.biases[i].detach())

    # ---- forward ----------------------------------------------------------------------------------
    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [2K, B, D] -> [2K, B, 2]: the policies' (loc, log-std) then the critics' (V, 0)."""
        h = x
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = self.act(h)
        return h

    @torch.no_grad()
    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """Critic values [K, n] of normalised observations [K, n, D] (policy half not computed)."""
        h = obs
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b[self.k:], h, w[self.k:])
            if i < last:
                h = self.act(h)
        return h[..., 0]

    def loss_terms(self, x: torch.Tensor, action: torch.Tensor, log_prob: torch.Tensor, loc: torch.Tensor,
                   scale: torch.Tensor, advantage: torch.Tensor, target: torch.Tensor, learn: torch.Tensor,
                   valid: torch.Tensor, kl_coeff: torch.Tensor, out: torch.Tensor | None = None
                   ) -> dict[str, torch.Tensor]:
        """Per-run loss terms [K] of one minibatch; every input [K, B] but x [K, B, D], kl_coeff [K].

        ``valid``: the row belongs to the minibatch (padding otherwise); ``learn``: it also enters the
        policy terms (``valid & learn_mask``). Value terms are means over the valid rows. ``out``: the
        networks' output [2K, B, 2] if already computed (else the autograd forward of x).
        """
        p = self.ppo
        k = self.k
        if out is None:
            out = self._forward(torch.cat([x, x], 0))
        new_loc = out[:k, :, 0]
        log_std = out[:k, :, 1].clamp(self.log_std_min, self.log_std_max)
        inv_scale = (-log_std).exp()
        value = out[k:, :, 0]
        n_learn = learn.sum(1, dtype=x.dtype).clamp_min(1)
        n_valid = valid.sum(1, dtype=x.dtype).clamp_min(1)
        if p.advantage_norm == "minibatch":  # ClipPPOLoss(normalize_advantage): sample std, eps = resolution
            advantage = self._standardize_rows(advantage, learn, n_learn)
        # -- clipped surrogate: ratio pi/pi_old clipped to [1 - eps, 1 + eps] (TorchRL clips its log) ---
        new_log_prob = -0.5 * ((action - new_loc) * inv_scale).pow(2) - log_std - _LOG_SQRT_2PI
        ratio = (new_log_prob - log_prob).exp()
        surrogate = torch.minimum(ratio * advantage, ratio.clamp(self.ratio_low, self.ratio_high) * advantage)
        # -- KL(pi_old || pi_new) of the Gaussians, analytic (torch's kl_divergence, in log-std form) ----
        var_ratio = (scale * inv_scale).pow(2)
        kl = 0.5 * (var_ratio + ((loc - new_loc) * inv_scale).pow(2) - 1.0) - scale.log() + log_std
        # One masked mean for the three policy terms (surrogate, KL, log-std -> entropy).
        policy = torch.where(learn, torch.stack([surrogate, kl, log_std]), 0.0).sum(-1) / n_learn
        surrogate_mean, kl_mean, log_std_mean = policy[0], policy[1], policy[2]
        entropy_mean = _ENTROPY_CONST + log_std_mean
        # -- value loss ---------------------------------------------------------------------------------
        if p.value_loss_type == "l2":
            vloss = (target - value).pow(2)
        else:
            vloss = distance_loss(target, value, loss_function=p.value_loss_type)
        if p.value_clip_mode == "rllib":
            vloss = vloss.clamp(0.0, p.value_clip)
        loss_critic = p.value_loss_coeff * (torch.where(valid, vloss, 0.0).sum(1) / n_valid)
        with torch.no_grad():
            eps = torch.finfo(target.dtype).eps
            v = value.detach()
            ev = 1.0 - self._pop_var(target - v, valid, n_valid) / (self._pop_var(target, valid, n_valid) + eps)
            lw = new_log_prob.detach() - log_prob
            clipped = ((lw < self.clip_low) | (lw > self.clip_high)).to(x.dtype)
            diag = torch.where(learn, torch.stack([-lw, clipped]), 0.0).sum(-1) / n_learn
        return {
            "loss_objective": -surrogate_mean,
            "loss_kl": kl_coeff * kl_mean if p.use_kl_penalty else torch.zeros(k),
            "loss_critic": loss_critic,
            "loss_entropy": -p.entropy_coeff * entropy_mean,
            "entropy": entropy_mean.detach(),
            "kl": kl_mean.detach(),
            "approx_kl": diag[0],
            "clip_fraction": diag[1],
            "explained_variance": ev,
        }

    @staticmethod
    def _pop_var(x: torch.Tensor, w: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        x = x.detach()
        mu = _masked_mean(x, w, n)
        return _masked_mean((x - mu.unsqueeze(1)) ** 2, w, n)

    @staticmethod
    def _standardize_rows(a: torch.Tensor, w: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        """losses.standardize(unbiased=True, eps=resolution) per run over the bool mask w."""
        mu = _masked_mean(a, w, n).unsqueeze(1)
        sq = torch.where(w, (a - mu) ** 2, 0.0).sum(1)
        std = (sq / (n - 1).clamp_min(1)).sqrt().clamp_min(torch.finfo(torch.float).resolution)
        return (a - mu) / std.unsqueeze(1)

    @torch.no_grad()
    def activations(self, x2: torch.Tensor) -> list[torch.Tensor]:
        """``step_grads``' forward of x2 [2K, B, D]: every layer's input in that layer's dtype, then the output.

        The activation of layer i - 1 writes layer i's dtype (tanh with an ``out`` of the other dtype: the
        cast costs no pass of its own). tanh and relu only.
        """
        last = len(self.weights) - 1
        dts = self.dtypes
        hs = [x2]
        for i, (w, b) in enumerate(zip(self.mm_weights, self.mm_biases, strict=True)):
            h = torch.baddbmm(b, hs[-1], w)
            if i < last:
                if dts[i + 1] == h.dtype:
                    h = h.tanh_() if self.ppo.activation == "tanh" else h.relu_()
                elif self.ppo.activation == "tanh":
                    h = torch.tanh(h, out=torch.empty_like(h, dtype=dts[i + 1]))
                else:
                    h = h.relu_().to(dts[i + 1])
            hs.append(h)
        return hs

    def step_grads(self, x: torch.Tensor, action: torch.Tensor, log_prob: torch.Tensor, loc: torch.Tensor,
                   scale: torch.Tensor, advantage: torch.Tensor, target: torch.Tensor, learn: torch.Tensor,
                   valid: torch.Tensor, kl_coeff: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """``loss_terms`` and the gradient of their sum in the leaves' ``.grad`` (overwritten).

        Autograd runs only from the networks' output to the loss; the MLP's backward is written out
        (bmm into the gradient buffers, the activation's derivative from its saved output), which
        saves the graph of the big layers. ELU goes through autograd entirely. The bf16 layers
        (``bf16_layers``) take bf16 inputs and gradients and give their weight gradient to the fp32
        buffer; everything from the output heads to the loss is fp32.
        """
        if self.ppo.activation == "elu":
            terms = self.loss_terms(x, action, log_prob, loc, scale, advantage, target, learn, valid, kl_coeff)
            totals = terms["loss_objective"] + terms["loss_critic"] + terms["loss_kl"] + terms["loss_entropy"]
            for t in self.leaves:
                t.grad.zero_()
            totals.sum().backward()
            return terms, totals.detach()
        last = len(self.weights) - 1
        tanh = self.ppo.activation == "tanh"
        dts = self.dtypes
        hs = self.activations(torch.cat([x, x], 0))
        if self.ppo.value_loss_type == "l2":
            terms, totals, g = self._analytic(hs[-1], action, log_prob, loc, scale, advantage, target, learn, valid,
                                              kl_coeff)
        else:
            out = hs[-1].requires_grad_(True)
            terms = self.loss_terms(x, action, log_prob, loc, scale, advantage, target, learn, valid, kl_coeff,
                                    out=out)
            totals = terms["loss_objective"] + terms["loss_critic"] + terms["loss_kl"] + terms["loss_entropy"]
            (g,) = torch.autograd.grad(totals.sum(), out)
            totals = totals.detach()
        with torch.no_grad():
            # g: the gradient wrt layer i's output, in layer i's dtype.
            for i in range(last, -1, -1):
                if dts[i] == torch.float32:
                    torch.bmm(hs[i].transpose(1, 2), g, out=self.weights[i].grad)
                    torch.sum(g, 1, keepdim=True, out=self.biases[i].grad)
                else:  # a bf16 product, copied into the fp32 buffer; the bias sum accumulates in fp32
                    self.weights[i].grad.copy_(torch.bmm(hs[i].transpose(1, 2), g, out=self._grad_low[i]))
                    torch.sum(g, 1, keepdim=True, dtype=torch.float32, out=self.biases[i].grad)
                if i == 0:
                    break
                g = torch.bmm(g, self.mm_weights[i].transpose(1, 2))
                # d tanh = 1 - tanh^2, from the saved output; the product writes layer i - 1's dtype.
                deriv = 1.0 - hs[i] * hs[i] if tanh else hs[i] > 0
                if dts[i - 1] == g.dtype:
                    g.mul_(deriv)
                else:
                    g = torch.mul(g, deriv, out=torch.empty_like(g, dtype=dts[i - 1]))
        return terms, totals

    @torch.no_grad()
    def _analytic(self, out: torch.Tensor, action: torch.Tensor, log_prob: torch.Tensor, loc: torch.Tensor,
                  scale: torch.Tensor, advantage: torch.Tensor, target: torch.Tensor, learn: torch.Tensor,
                  valid: torch.Tensor, kl_coeff: torch.Tensor
                  ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """``loss_terms`` of the output ``out`` [2K, B, 2], their per-run sum and its gradient wrt ``out``.

        The derivatives written out (l2 value loss): with z = (a - mu) / sigma, log pi = -z^2/2 -
        log sigma - c, so d/dmu = z / sigma and d/dlog sigma = z^2 - 1; the surrogate min(rA, clip(r)A)
        passes r A d(log pi) where rA is the smaller (clip's branch has no gradient); the KL term
        0.5 (s^2/sigma^2 + (mu_old - mu)^2/sigma^2 - 1) - log s + log sigma gives (mu - mu_old)/sigma^2
        and 1 - s^2/sigma^2 - (mu_old - mu)^2/sigma^2; masked steps get exactly zero (where, as the loss).
        """
        p = self.ppo
        k = self.k
        mu = out[:k, :, 0]
        ls_raw = out[:k, :, 1]
        ls = ls_raw.clamp(self.log_std_min, self.log_std_max)
        inv2 = (-2.0 * ls).exp()
        value = out[k:, :, 0]
        n_learn = learn.sum(1, dtype=out.dtype).clamp_min(1).unsqueeze(1)
        n_valid = valid.sum(1, dtype=out.dtype).clamp_min(1).unsqueeze(1)
        if p.advantage_norm == "minibatch":
            advantage = self._standardize_rows(advantage, learn, n_learn[:, 0])
        diff = action - mu
        z2 = diff * diff * inv2
        new_log_prob = -0.5 * z2 - ls - _LOG_SQRT_2PI
        lw = new_log_prob - log_prob
        ratio = lw.exp()
        gain1 = ratio * advantage
        gain2 = ratio.clamp(self.ratio_low, self.ratio_high) * advantage
        surrogate = torch.minimum(gain1, gain2)
        var_ratio = scale * scale * inv2
        d_old = loc - mu
        t1 = d_old * d_old * inv2
        kl = 0.5 * (var_ratio + t1 - 1.0) - scale.log() + ls
        # d loss / d log pi_new, per step (policy terms are means over the learn mask)
        d_lp = torch.where(gain1 <= gain2, gain1, 0.0).neg_().div_(n_learn)
        d_mu = d_lp * diff * inv2
        d_ls = d_lp * (z2 - 1.0)
        if p.use_kl_penalty:
            c = kl_coeff.unsqueeze(1) / n_learn
            d_mu -= c * d_old * inv2
            d_ls += c * (1.0 - var_ratio - t1)
        if p.entropy_coeff:
            d_ls -= p.entropy_coeff / n_learn
        d_ls *= (ls_raw >= self.log_std_min) & (ls_raw <= self.log_std_max)
        err = value - target
        sq = err * err
        d_v = (2.0 * p.value_loss_coeff) * err / n_valid
        if p.value_clip_mode == "rllib":
            d_v *= sq <= p.value_clip
            sq = sq.clamp(0.0, p.value_clip)
        g = torch.zeros_like(out)
        g[:k, :, 0] = torch.where(learn, d_mu, 0.0)
        g[:k, :, 1] = torch.where(learn, d_ls, 0.0)
        g[k:, :, 0] = torch.where(valid, d_v, 0.0)
        pol = torch.where(learn, torch.stack([surrogate, kl, ls, -lw, ((lw < self.clip_low) | (lw > self.clip_high))
                                              .to(out.dtype)]), 0.0).sum(-1) / n_learn[:, 0]
        loss_critic = p.value_loss_coeff * (torch.where(valid, sq, 0.0).sum(1) / n_valid[:, 0])
        eps = torch.finfo(target.dtype).eps
        ev = 1.0 - self._pop_var(err, valid, n_valid[:, 0]) / (self._pop_var(target, valid, n_valid[:, 0]) + eps)
        entropy = _ENTROPY_CONST + pol[2]
        terms = {"loss_objective": -pol[0], "loss_kl": kl_coeff * pol[1] if p.use_kl_penalty else torch.zeros(k),
                 "loss_critic": loss_critic, "loss_entropy": -p.entropy_coeff * entropy, "entropy": entropy,
                 "kl": pol[1], "approx_kl": pol[3], "clip_fraction": pol[4], "explained_variance": ev}
        totals = terms["loss_objective"] + terms["loss_critic"] + terms["loss_kl"] + terms["loss_entropy"]
        return terms, totals, g

    # ---- the update -------------------------------------------------------------------------------
    def _advantages(self, data: Sequence[RunData]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Per run (advantage [n], value target [n], V(obs) [n]): TorchRL's GAE on the current critics."""
        p = self.ppo
        out = []
        n_max = max(d.n for d in data)
        obs = torch.zeros(self.k, n_max, self.obs_dim)
        nxt = torch.zeros(self.k, n_max, self.obs_dim)
        for i, d in enumerate(data):
            obs[i, : d.n] = d.obs
            nxt[i, : d.n] = d.next_obs
        v, v_next = self.values(obs), self.values(nxt)
        for i, d in enumerate(data):
            with torch.no_grad():
                adv, target = vec_generalized_advantage_estimate(
                    p.gamma, p.gae_lambda, v[i, : d.n, None], v_next[i, : d.n, None], d.reward[:, None],
                    d.done[:, None], d.terminated[:, None], time_dim=-2)
                if p.advantage_norm == "batch":  # RLlib: standardize_fields(["advantages"])
                    adv = standardize(adv, d.learn_mask, unbiased=False, eps=1e-4)
            out.append((adv[:, 0], target[:, 0], v[i, : d.n]))
        return out

    def _pack(self, data: Sequence[RunData], adv: Sequence[tuple[torch.Tensor, ...]], n_max: int) -> torch.Tensor:
        table = torch.zeros(self.k, n_max + 1, _C_OBS + self.obs_dim)  # + 1: a padding row every index can point at
        for i, (d, (a, t, v)) in enumerate(zip(data, adv, strict=True)):
            n = d.n
            table[i, :n, _C_OBS:] = d.obs
            table[i, :n, _C_ACT] = d.action
            table[i, :n, _C_LOGP] = d.log_prob
            table[i, :n, _C_LOC] = d.loc
            table[i, :n, _C_SCALE] = d.scale
            table[i, :n, _C_ADV] = a
            table[i, :n, _C_TGT] = t
            table[i, :n, _C_LEARN] = d.learn_mask.to(table.dtype)
            table[i, :n, _C_VALID] = 1.0
            table[i, :n, _C_OLDV] = v
            table[i, n:, _C_SCALE] = 1.0  # padding: finite logs
        return table

    def update(self, data: Sequence[RunData], lrs: Sequence[float], kl_coeffs: Sequence[float],
               generators: Sequence[torch.Generator], shuffle: Sequence[bool] | None = None) -> list[dict[str, float]]:
        """One PPO update of every run on its batch; ``shuffle``: per run (default ppo.shuffle_minibatches)."""
        p = self.ppo
        k = self.k
        if len(data) != k or len(lrs) != k or len(kl_coeffs) != k or len(generators) != k:
            raise ValueError(f"one batch, lr, KL coefficient and generator per run ({k})")
        ns = [d.n for d in data]
        n_max = max(ns)
        mb = min(p.minibatch_size, n_max)
        kl_t = torch.tensor([float(c) for c in kl_coeffs])
        same_lr = all(lr == lrs[0] for lr in lrs)
        history: list[torch.Tensor] = []
        steps_active: list[list[bool]] = []
        rows = torch.arange(k).unsqueeze(1)
        adv = self._advantages(data)
        table = self._pack(data, adv, n_max)
        shuffle = [p.shuffle_minibatches] * k if shuffle is None else list(shuffle)
        for epoch in range(p.num_epochs):
            if p.gae_every_epoch and epoch > 0:
                table = self._pack(data, self._advantages(data), n_max)
            idx = torch.full((k, n_max), n_max, dtype=torch.long)  # n_max: the padding row
            for i, (n, gen) in enumerate(zip(ns, generators, strict=True)):
                idx[i, :n] = torch.randperm(n, generator=gen) if shuffle[i] else torch.arange(n)
            shuffled = table[rows, idx]
            # Column-major copies, once per epoch: every minibatch input below is a contiguous slice.
            obs_all = shuffled[..., _C_OBS:].contiguous()
            cols = shuffled[..., _C_ACT:_C_OBS].permute(2, 0, 1).contiguous()  # [columns, K, N]
            flags = cols[_C_VALID - _C_ACT] > 0, cols[_C_LEARN - _C_ACT] > 0
            for start in range(0, n_max, mb):
                size = [min(mb, n - start) for n in ns]
                active = [s >= 2 or (n < 2 and s > 0) for s, n in zip(size, ns, strict=True)]
                if not any(active):
                    continue
                end = start + mb
                act, logp, loc, scale, adv, tgt = cols[: _C_TGT - _C_ACT + 1, :, start:end].unbind(0)
                valid = flags[0][:, start:end]
                if not all(active):
                    valid = valid & torch.tensor(active).unsqueeze(1)
                learn = valid & flags[1][:, start:end]
                terms, totals = self.step_grads(obs_all[:, start:end], act, logp, loc, scale, adv, tgt, learn, valid,
                                                kl_t)
                if not bool(torch.isfinite(totals).all()):
                    bad = [i for i in range(k) if active[i] and not math.isfinite(float(totals[i].detach()))]
                    if bad:
                        i = bad[0]
                        raise FloatingPointError(
                            f"run {i}: non-finite loss in epoch {epoch} (objective "
                            f"{float(terms['loss_objective'][i])}, value {float(terms['loss_critic'][i])}, kl "
                            f"{float(terms['kl'][i])})")
                if p.max_grad_norm > 0:
                    self._clip_grads(p.max_grad_norm)
                self._adam(lrs, active, same_lr)
                self._refresh_bf16()
                # Metrics of every step stacked once at the end (no per-step conversions).
                history.append(torch.stack([terms[key].detach() for key in METRIC_KEYS], 1))
                steps_active.append(active)
        if history:
            act = torch.tensor(steps_active).unsqueeze(-1)  # [steps, K, 1]
            sums = torch.where(act, torch.stack(history).to(torch.float64), 0.0).sum(0)
            counts = act[..., 0].sum(0).tolist()
        else:
            sums, counts = torch.zeros(k, len(METRIC_KEYS), dtype=torch.float64), [0] * k
        results = []
        for i in range(k):
            c = max(counts[i], 1)
            results.append({key: float(sums[i, j]) / c for j, key in enumerate(METRIC_KEYS)}
                           | {"grad_steps": counts[i]})
        return results

    def _clip_grads(self, max_norm: float) -> None:
        """torch.nn.utils.clip_grad_norm_ per run (its own parameters' total norm)."""
        for views in self.grad_views:
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in views]))
            coef = (max_norm / (norm + 1e-6)).clamp(max=1.0)
            for g in views:
                g.mul_(coef)

    def _adam(self, lrs: Sequence[float], active: Sequence[bool], same_lr: bool) -> None:
        """One fused Adam step: on the stacked tensors when the runs agree, else run by run."""
        p = self.ppo
        kw = {"beta1": 0.9, "beta2": 0.999, "weight_decay": 0.0, "eps": p.adam_eps, "amsgrad": False,
              "maximize": False}
        steps_equal = all(float(s) == float(self.steps[0]) for s in self.steps) if self.k > 1 else True
        if same_lr and all(active) and steps_equal:
            for s in self.steps:
                s.add_(1)
            n = len(self.leaves)
            torch._fused_adam_([t.detach() for t in self.leaves], [t.grad for t in self.leaves], self.exp_avg,
                               self.exp_avg_sq, [], [self.steps[0]] * n, lr=float(lrs[0]), **kw)
            return
        for i in range(self.k):
            if not active[i]:
                continue
            self.steps[i].add_(1)
            views = self.param_views[i]
            torch._fused_adam_(views, self.grad_views[i], self.avg_views[i], self.sq_views[i], [],
                               [self.steps[i]] * len(views), lr=float(lrs[i]), **kw)
