"""Networks with a certified Lipschitz constant (docs/design.md §2).

For an MLP ``f = W_n ∘ σ ∘ … ∘ σ ∘ W_1``, ``Lip(f) ≤ Π_l ‖W_l‖₂ · Π_l Lip(σ_l)``. Each layer of a
:class:`LipschitzMLP` is spectral-normalised and scaled by ``L^(1/n)``, so the product targets ``L``.

Spectral normalisation (torch's ``spectral_norm`` scheme, computed by :class:`LipschitzLinear` itself
for speed) estimates ``σ_max(W)`` by power iteration, which *under*-estimates it and only updates in
training mode, so the normalised weight can have a norm a little above 1. The number reported to
users, :func:`certified_lipschitz`, is therefore never the target: it is recomputed from the exact
spectral norm (``torch.linalg.matrix_norm(W, ord=2)``) of the weight the network really applies.

Units: a network's constant is in the units of its input and output tensors. For an actor those are
the (normalised) observations the network sees and the actions in ``[-1, 1]`` before unscaling.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from contextlib import contextmanager

import torch as th
from torch import nn
from torch.nn import functional as F

from lipsafe.common.precision import exact_matmul
from lipsafe.common.validation import check_int, check_number

# Lipschitz constants of element-wise activations (sup of |σ'|).
# SiLU: max of d/dx[x·sigmoid(x)] = 1.099839… (at x ≈ 2.3994); GELU: max of d/dx[x·Φ(x)] = 1.128904…
# (at x = √2). Both rounded *up*, so a bound built from them stays a bound.
SILU_LIPSCHITZ = 1.09984
GELU_LIPSCHITZ = 1.12891

LIPSCHITZ_BUDGETS = ("layer", "product")  # how a LipschitzMLP spends its bound

_EPS = 1e-12  # spectral_norm's eps in the normalisation of u and v

_UNCERTIFIABLE = (
    nn.modules.batchnorm._BatchNorm,
    nn.LayerNorm,
    nn.GroupNorm,
    nn.modules.instancenorm._InstanceNorm,
    nn.MultiheadAttention,
)


def activation_lipschitz(module: nn.Module) -> float:
    """Lipschitz constant of an element-wise activation module.

    :param module: an activation such as ``nn.ReLU()`` or ``nn.Tanh()``.
    :return: the smallest ``L`` with ``|σ(x) − σ(y)| ≤ L |x − y|``.
    :raises TypeError: for a module that is not a known activation.
    """
    if isinstance(module, (nn.ReLU, nn.Tanh, nn.Hardtanh, nn.Softplus, nn.Identity, nn.ReLU6, nn.Softsign)):
        return 1.0
    if isinstance(module, nn.LeakyReLU):
        return max(1.0, abs(module.negative_slope))
    if isinstance(module, nn.ELU):
        return max(1.0, float(module.alpha))
    if isinstance(module, nn.Sigmoid):
        return 0.25
    if isinstance(module, nn.SiLU):
        return SILU_LIPSCHITZ
    if isinstance(module, nn.GELU):
        return GELU_LIPSCHITZ
    raise TypeError(f"{type(module).__name__} is not an activation with a known Lipschitz constant")


class LipschitzLinear(nn.Module):
    """A spectral-normalised linear layer followed by a fixed scale: ``y = scale · (W/σ̂(W) x + b)``.

    ``σ̂`` is the power-iteration estimate of torch's ``spectral_norm`` (same initialisation: 15 steps
    from random ``u``, ``v``; ``n_power_iterations`` steps per training-mode forward, none in eval mode;
    ``σ̂ = uᵀ W v`` with the gradient flowing through ``W`` only); the bias starts as ``nn.Linear``'s divided
    by the initial ``σ̂``, so the layer starts as ``nn.Linear`` rescaled. The layer computes it itself instead
    of through ``torch.nn.utils.parametrize``, whose per-call overhead slowed every actor forward on a
    CPU (the spectral-norm actor's remaining cost per update: ``benchmarks/update_cost.py``).

    :param in_features: input size.
    :param out_features: output size.
    With ``normalise=False`` the layer is ``nn.Linear`` itself (``y = W x + b``, its initialisation
    untouched) that keeps the power-iteration vectors, so that a :class:`LipschitzMLP` with
    ``budget="product"`` can read ``σ̂`` and scale the layer itself (:meth:`scaled_forward`).

    :param in_features: input size.
    :param out_features: output size.
    :param scale: the layer's target Lipschitz constant (``L^(1/n)`` inside a :class:`LipschitzMLP`).
    :param n_power_iterations: power-iteration steps per training-mode forward pass.
    :param normalise: divide the weight by ``σ̂`` (``False``: a plain linear layer; ``scale`` must be 1).
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        scale: float = 1.0,
        n_power_iterations: int = 1,
        normalise: bool = True,
    ):
        super().__init__()
        check_number("scale", scale, strict=True)
        check_int("n_power_iterations", n_power_iterations, 1)
        if not normalise and scale != 1.0:
            raise ValueError(f"scale={scale} needs normalise=True: a layer that is not normalised applies W itself")
        linear = nn.Linear(in_features, out_features)  # nn.Linear's initialisation
        self.weight = nn.Parameter(linear.weight.detach().clone())
        self.bias = nn.Parameter(linear.bias.detach().clone())
        self.scale = float(scale)
        self.n_power_iterations = int(n_power_iterations)
        self.normalise = bool(normalise)
        self.register_buffer("_u", F.normalize(self.weight.new_empty(out_features).normal_(0, 1), dim=0, eps=_EPS))
        self.register_buffer("_v", F.normalize(self.weight.new_empty(in_features).normal_(0, 1), dim=0, eps=_EPS))
        self.power_iteration(15)
        # Start as nn.Linear rescaled to the target norm, (scale/σ̂)·(W x + b): dividing the weight alone
        # would leave the bias dominant (σ̂ ≈ 6 for a 3→256 layer), and a ReLU whose bias outweighs its
        # input is off everywhere (14 % of an L = 5 actor's first-layer units on Pendulum, against 0.1 %).
        if self.normalise:
            with th.no_grad():
                self.bias.div_(self._sigma())

    @property
    def in_features(self) -> int:
        return self.weight.shape[1]

    @property
    def out_features(self) -> int:
        return self.weight.shape[0]

    @th.no_grad()
    def power_iteration(self, steps: int | None = None) -> None:
        """Refine ``u``, ``v`` toward the top singular vectors of ``W`` (``n_power_iterations`` steps by default)."""
        with exact_matmul():
            for _ in range(self.n_power_iterations if steps is None else steps):
                F.normalize(th.mv(self.weight, self._v), dim=0, eps=_EPS, out=self._u)
                F.normalize(th.mv(self.weight.t(), self._u), dim=0, eps=_EPS, out=self._v)

    def _sigma(self) -> th.Tensor:
        """``σ̂ = uᵀ W v`` from the current vectors (a 0-d tensor, differentiable through ``W``)."""
        u, v = self._u, self._v
        if th.is_grad_enabled():  # autograd keeps u, v for the backward pass; later steps update them in place
            u, v = u.clone(), v.clone()
        with exact_matmul():
            return th.dot(u, th.mv(self.weight, v))

    def _scaled(self) -> tuple[th.Tensor, th.Tensor]:
        """``(scale · W/σ̂, scale · b)`` from the current ``u``, ``v`` (``(W, b)`` when not normalising)."""
        if not self.normalise:
            return self.weight, self.bias
        return self.weight / (self._sigma() / self.scale), self.bias * self.scale

    def scaled_forward(self, x: th.Tensor, factor: th.Tensor) -> th.Tensor:
        """``factor · W x + b`` (no power-iteration step: the owning network takes it)."""
        if not th.is_grad_enabled() and x.dim() == 2 and x.device.type == "cpu":
            return th.addmm(self.bias, x, self.weight.t(), alpha=float(factor))
        return F.linear(x, self.weight * factor, self.bias)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.training:
            self.power_iteration()
        if not self.normalise:
            return F.linear(x, self.weight, self.bias)
        if not th.is_grad_enabled() and x.dim() == 2 and x.device.type == "cpu":
            # Acting and target values: one fused op, scale·(x Wᵀ)/σ̂ + scale·b, without materialising W/σ̂
            # (σ̂ as a Python number costs no device sync on a CPU).
            alpha = self.scale / float(self._sigma())
            return th.addmm(self.bias, x, self.weight.t(), beta=self.scale, alpha=alpha)
        weight, bias = self._scaled()
        return F.linear(x, weight, bias)

    def effective_weight(self) -> th.Tensor:
        """The matrix this layer applies (normalised weight times scale), without a power-iteration step."""
        with th.no_grad():
            return self._scaled()[0]  # a fresh tensor: W / (σ̂ / scale)

    def extra_repr(self) -> str:
        normalised = "" if self.normalise else ", normalise=False"
        return f"in_features={self.in_features}, out_features={self.out_features}, scale={self.scale:.4g}{normalised}"


class ScaledTanh(nn.Module):
    """Output squashing ``c + h ⊙ tanh(x)``; Lipschitz constant ``max |h|``.

    :param scale: ``h``, a float or one value per output.
    :param offset: ``c``, a float or one value per output.
    """

    def __init__(
        self, scale: float | Sequence[float] | th.Tensor = 1.0, offset: float | Sequence[float] | th.Tensor = 0.0
    ):
        super().__init__()
        self.register_buffer("scale", th.as_tensor(scale, dtype=th.float32).clone())
        self.register_buffer("offset", th.as_tensor(offset, dtype=th.float32).clone())

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.offset + self.scale * th.tanh(x)


class LipschitzMLP(nn.Sequential):
    """An MLP whose Lipschitz constant (ℓ2 → ℓ2) targets ``lipschitz``.

    How the bound is spent (``budget``):

    - ``"layer"``: every linear layer is spectral-normalised and scaled by ``lipschitz^(1/n_layers)``, so
      each layer's norm is *fixed* at that share whatever the data asks;
    - ``"product"``: the layers are free (``nn.Linear``'s initialisation, untouched) until the product of
      their norms ``P = Π σ̂_l`` exceeds ``lipschitz``; then every weight is multiplied by
      ``(lipschitz / P)^(1/n_layers)``, so only the product is held. A layer may then be steeper than
      ``lipschitz^(1/n)`` where another is flatter, and the network starts as stable-baselines3's MLP.

    Activations must be 1-Lipschitz (ReLU, tanh, ELU with α ≤ 1, …). The certified bound of the current
    weights is :meth:`certified_lipschitz` (exact norms of the weights applied, in either budget).

    :param input_dim: input size.
    :param output_dim: output size.
    :param net_arch: hidden layer sizes.
    :param lipschitz: target Lipschitz constant of the whole network (before ``output_scale``).
    :param activation_fn: hidden activation class; it must be 1-Lipschitz.
    :param squash_output: end with ``offset + output_scale ⊙ tanh(·)``.
    :param output_scale: ``h`` of the tanh output (its max multiplies the bound).
    :param output_offset: ``c`` of the tanh output.
    :param n_power_iterations: power-iteration steps of spectral normalisation per training forward.
    :param budget: ``"layer"`` (a fixed share per layer) or ``"product"`` (only the product held).
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        net_arch: Sequence[int] = (64, 64),
        lipschitz: float = 1.0,
        activation_fn: type[nn.Module] = nn.ReLU,
        squash_output: bool = False,
        output_scale: float | Sequence[float] = 1.0,
        output_offset: float | Sequence[float] = 0.0,
        n_power_iterations: int = 1,
        budget: str = "layer",
    ):
        if not (isinstance(lipschitz, (int, float)) and math.isfinite(lipschitz) and lipschitz > 0):
            raise ValueError(f"lipschitz must be a finite number > 0, got {lipschitz!r}")
        if budget not in LIPSCHITZ_BUDGETS:
            raise ValueError(f"budget must be one of {LIPSCHITZ_BUDGETS}, got {budget!r}")
        if input_dim < 1 or output_dim < 1:
            raise ValueError(f"input_dim and output_dim must be >= 1, got {input_dim} and {output_dim}")
        activation = activation_fn()
        if activation_lipschitz(activation) != 1.0:
            raise ValueError(
                f"activation_fn={activation_fn.__name__} is not 1-Lipschitz "
                f"(constant {activation_lipschitz(activation)}); use nn.ReLU, nn.Tanh or nn.ELU"
            )
        sizes = [input_dim, *net_arch, output_dim]
        n_layers = len(sizes) - 1
        per_layer = float(lipschitz) ** (1.0 / n_layers) if budget == "layer" else 1.0
        layers: list[nn.Module] = []
        for i in range(n_layers):
            layers.append(
                LipschitzLinear(sizes[i], sizes[i + 1], per_layer, n_power_iterations, normalise=budget == "layer")
            )
            if i < n_layers - 1:
                layers.append(activation_fn())
        if squash_output:
            layers.append(ScaledTanh(output_scale, output_offset))
        super().__init__(*layers)
        self.target_lipschitz = float(lipschitz)
        self.budget = budget
        # Found once: the product budget's forward visits them every call (a tuple is not registered twice).
        self._linear_layers = tuple(m for m in self if isinstance(m, LipschitzLinear))

    def _linears(self) -> tuple[LipschitzLinear, ...]:
        return self._linear_layers

    def product_factor(self) -> th.Tensor:
        """``min(1, L / Π σ̂_l)^(1/n)``, the factor of every weight under ``budget="product"`` (differentiable
        through the ``σ̂``, as spectral normalisation is)."""
        linears = self._linears()
        product = th.stack([layer._sigma() for layer in linears]).prod()
        return th.clamp(self.target_lipschitz / product, max=1.0) ** (1.0 / len(linears))

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.budget == "layer":
            return super().forward(x)
        if self.training:
            for layer in self._linears():
                layer.power_iteration()
        factor = self.product_factor()
        for module in self:
            x = module.scaled_forward(x, factor) if isinstance(module, LipschitzLinear) else module(x)
        return x

    def applied_weights(self) -> list[th.Tensor]:
        """The matrix each linear layer applies, in order (no power-iteration step)."""
        if self.budget == "layer":
            return [layer.effective_weight() for layer in self._linears()]
        with th.no_grad():
            factor = self.product_factor()
            return [layer.weight * factor for layer in self._linears()]

    def certified_lipschitz(self) -> float:
        """Certified bound from the exact spectral norms of the current weights."""
        return certified_lipschitz(self)


def _layer_bound(module: nn.Module, name: str) -> float:
    """Lipschitz bound of one layer of a sequential network."""
    if isinstance(module, LipschitzLinear):
        return float(th.linalg.matrix_norm(module.effective_weight().double(), ord=2))
    if isinstance(module, nn.Linear):
        # A parametrised nn.Linear (e.g. spectral_norm applied by the user) is read in eval mode so the
        # bound is that of the weight applied at inference, and no power-iteration step is taken.
        was_training = module.training
        module.eval()
        try:
            with th.no_grad():
                weight = module.weight.detach().double()
        finally:
            module.train(was_training)
        return float(th.linalg.matrix_norm(weight, ord=2))
    if isinstance(module, nn.Conv2d):
        return conv2d_lipschitz(module)
    if isinstance(module, ScaledTanh):
        return float(module.scale.abs().max())
    if isinstance(module, (nn.Flatten, nn.Dropout)):
        return 1.0  # Dropout is the identity in eval mode, where a certified network is deployed
    if isinstance(module, LipschitzMLP) and module.budget == "product":
        weights = iter(module.applied_weights())  # the layers' own weights lack the network's factor
        return math.prod(
            float(th.linalg.matrix_norm(next(weights).double(), ord=2))
            if isinstance(child, LipschitzLinear)
            else _layer_bound(child, f"{name}.{i}")
            for i, child in enumerate(module)
        )
    if isinstance(module, nn.Sequential):
        return math.prod(_layer_bound(child, f"{name}.{i}") for i, child in enumerate(module))
    if isinstance(module, _UNCERTIFIABLE):
        raise TypeError(
            f"cannot certify layer '{name}' ({type(module).__name__}): normalisation layers have no "
            "batch-independent Lipschitz bound; remove them from a certified network"
        )
    try:
        return activation_lipschitz(module)
    except TypeError:
        raise TypeError(
            f"cannot certify layer '{name}' ({type(module).__name__}): certified_lipschitz supports "
            "Linear, LipschitzLinear, Conv2d, element-wise activations, ScaledTanh, Flatten, Dropout and "
            "nn.Sequential of these"
        ) from None


def _max_reads(kernel: int, stride: int, dilation: int) -> int:
    """Most kernel offsets ``p`` that read one input position along an axis (``i·stride + p·dilation = t``)."""
    residues = [(p * dilation) % stride for p in range(kernel)]
    return max(residues.count(r) for r in set(residues))


@th.no_grad()
def conv2d_lipschitz(conv: nn.Conv2d) -> float:
    """Certified ℓ2 bound of a 2-D convolution (bias excluded: it does not change differences), the
    smaller of two bounds valid for every input size (zero padding reads zeros, so it only drops terms):

    - ``Σ_{p,q} ‖K[:, :, p, q]‖₂``: for one kernel offset the convolution mixes channels at input pixels
      that no two output pixels share, and the convolution is the sum over offsets;
    - ``√(r_h r_w) ‖K_mat‖₂``: the convolution is ``K_mat`` (``out × in·kh·kw``) applied to the patches of
      the input, which repeat each pixel at most ``r_h r_w`` times (``r``: offsets reading one position,
      ``⌈k/stride⌉`` without dilation).

    With ``groups > 1`` the matrices are block diagonal: the largest block's norm.
    :func:`conv2d_operator_norm` estimates the exact norm for one input size (a check, not a certificate).

    :raises TypeError: for padding modes other than ``"zeros"`` (reflection repeats pixels).
    """
    if conv.padding_mode != "zeros":
        raise TypeError(f"cannot certify a Conv2d with padding_mode={conv.padding_mode!r}: use 'zeros'")
    weight = conv.weight.detach().double()  # (out, in / groups, kh, kw)
    blocks = weight.reshape(conv.groups, -1, *weight.shape[1:])  # (groups, out / groups, in / groups, kh, kw)
    per_offset = th.linalg.matrix_norm(blocks.permute(3, 4, 0, 1, 2), ord=2).amax(dim=-1).sum()
    patches = th.linalg.matrix_norm(blocks.flatten(start_dim=2), ord=2).amax()
    (kh, kw), (sh, sw), (dh, dw) = conv.kernel_size, conv.stride, conv.dilation
    repeats = _max_reads(kh, sh, dh) * _max_reads(kw, sw, dw)
    return float(min(per_offset, math.sqrt(repeats) * patches))


@th.no_grad()
def conv2d_operator_norm(conv: nn.Conv2d, input_shape: tuple[int, int, int], n_iterations: int = 200) -> float:
    """Power-iteration estimate of a convolution's exact operator norm (bias excluded) for inputs of
    ``input_shape`` ``(channels, height, width)``: iterate ``x ← Aᵀ A x`` with the convolution ``A`` and its
    transpose (autograd's vector–Jacobian product). A *lower* estimate of the norm, converging to it —
    a check of :func:`conv2d_lipschitz`, never a certificate."""
    x = th.randn(1, *input_shape, dtype=conv.weight.dtype, device=conv.weight.device)

    def apply(v: th.Tensor) -> th.Tensor:
        return F.conv2d(v, conv.weight, None, conv.stride, conv.padding, conv.dilation, conv.groups)

    norm = 0.0
    for _ in range(n_iterations):
        x = x / th.linalg.vector_norm(x)
        with th.enable_grad():
            v = x.detach().requires_grad_()
            y = apply(v)
            (x,) = th.autograd.grad(y, v, grad_outputs=y)  # Aᵀ A x
        norm = float(th.linalg.vector_norm(y))
    return norm


def certified_lipschitz(module: nn.Module) -> float:
    """Certified ℓ2 Lipschitz bound ``Π_l ‖W_l‖₂ · Π_l Lip(σ_l)`` of a sequential network (docs/design.md §2).

    Singular values are computed exactly (``torch.linalg.matrix_norm(W, ord=2)`` in float64), never
    taken from spectral normalisation's power-iteration estimate, and no power-iteration step is taken.

    :param module: an ``nn.Sequential`` (e.g. :class:`LipschitzMLP` or SB3's ``actor.mu``), a linear
        layer or an activation.
    :return: ``L`` such that ``‖f(x) − f(y)‖₂ ≤ L ‖x − y‖₂`` for all inputs.
    :raises TypeError: naming the first layer that cannot be certified (normalisation layers, pooling,
        custom modules). Convolutions use :func:`conv2d_lipschitz`.
    """
    if not isinstance(module, nn.Module):
        raise TypeError(f"certified_lipschitz expects a torch.nn.Module, got {type(module).__name__}")
    return _layer_bound(module, type(module).__name__)


@th.no_grad()
def empirical_lipschitz(module: nn.Module, x: th.Tensor, y: th.Tensor) -> float:
    """Largest observed ratio ``‖f(x_i) − f(y_i)‖₂ / ‖x_i − y_i‖₂`` over paired rows (a lower bound).

    :param module: the network, evaluated as it is (call ``.eval()`` first for deployment behaviour).
    :param x: inputs, shape ``(N, d)``.
    :param y: inputs paired with ``x``, same shape.
    """
    if x.shape != y.shape or x.dim() != 2:
        raise ValueError(f"x and y must both have shape (N, d), got {tuple(x.shape)} and {tuple(y.shape)}")
    input_gap = th.linalg.vector_norm(x - y, dim=1)
    keep = input_gap > 0
    if not bool(keep.any()):
        raise ValueError("all pairs are identical: the ratio is undefined")
    output_gap = th.linalg.vector_norm(module(x) - module(y), dim=1)
    return float((output_gap[keep] / input_gap[keep]).max())


@th.no_grad()
def polyak_update(params: Iterable[th.Tensor], targets: Iterable[th.Tensor], tau: float) -> None:
    """Stable-baselines3's ``polyak_update`` (``target ← (1 − τ) target + τ param``, the same two operations,
    so bit-identical), as two ``foreach`` calls instead of a Python loop of two ops per tensor."""
    params, targets = list(params), list(targets)
    if len(params) != len(targets):
        raise ValueError(f"polyak_update needs as many targets as parameters, got {len(targets)} and {len(params)}")
    if targets:
        th._foreach_mul_(targets, 1.0 - tau)
        th._foreach_add_(targets, params, alpha=tau)


@contextmanager
def frozen(module: nn.Module):
    """Evaluate ``module`` without gradients for its own parameters (gradients still flow to its inputs).

    The actor's loss differentiates through the critic only for ``∂Q/∂a``; stable-baselines3 also fills the
    critic's parameter gradients there, which its next critic step discards (``zero_grad``): skipping
    them removes half of that backward pass and changes no update."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p in params:
            p.requires_grad_(True)
