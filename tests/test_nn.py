import math

import numpy as np
import pytest
import torch as th
from scipy import optimize, special
from stable_baselines3 import TD3
from torch import nn

from lipsafe.nn import (
    GELU_LIPSCHITZ,
    SILU_LIPSCHITZ,
    LipschitzLinear,
    LipschitzMLP,
    ScaledTanh,
    activation_lipschitz,
    certified_lipschitz,
    conv2d_lipschitz,
    conv2d_operator_norm,
    empirical_lipschitz,
)


def random_pairs(n: int, dim: int, scale: float = 1.0, seed: int = 0):
    gen = th.Generator().manual_seed(seed)
    x = th.randn(n, dim, generator=gen) * 3
    # Mix close pairs (local slopes) and far pairs.
    close = x + scale * 1e-2 * th.randn(n, dim, generator=gen)
    far = th.randn(n, dim, generator=gen) * 3
    return th.cat([x, x]), th.cat([close, far])


@pytest.mark.parametrize("lipschitz", [0.5, 1.0, 4.0])
@pytest.mark.parametrize("activation", [nn.ReLU, nn.Tanh])
def test_certified_bound_dominates_empirical_ratio_random_network(lipschitz, activation):
    th.manual_seed(1)
    net = LipschitzMLP(5, 3, net_arch=[32, 32], lipschitz=lipschitz, activation_fn=activation).eval()
    bound = net.certified_lipschitz()
    x, y = random_pairs(20_000, 5)
    assert empirical_lipschitz(net, x, y) <= bound * (1 + 1e-6)
    # Power iteration under-estimates σ, so the certificate is near the target, not below it by much.
    assert 0.5 * lipschitz < bound < 1.5 * lipschitz


def fit_steep_target(net: nn.Module) -> None:
    """300 Adam steps toward ``sin(3 x₀) x₁`` on [-2, 2]²: a target steep enough that the constraint binds."""
    optimiser = th.optim.Adam(net.parameters(), lr=3e-3)
    inputs = th.rand(512, 2) * 4 - 2
    targets = th.sin(3 * inputs[:, :1]) * inputs[:, 1:]
    for _ in range(300):
        loss = ((net(inputs) - targets) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    net.eval()


def test_certified_bound_dominates_empirical_ratio_trained_network():
    th.manual_seed(2)
    net = LipschitzMLP(2, 1, net_arch=[64, 64], lipschitz=3.0, squash_output=True, output_scale=2.0)
    fit_steep_target(net)
    bound = certified_lipschitz(net)
    x, y = random_pairs(20_000, 2, seed=3)
    empirical = empirical_lipschitz(net, x, y)
    assert empirical <= bound * (1 + 1e-6)
    # Fitting the steep target pushes the network against its constraint.
    assert empirical > 0.2 * bound


def test_bound_is_tight_for_single_linear_layer():
    th.manual_seed(3)
    layer = nn.Linear(3, 4)
    bound = certified_lipschitz(layer)
    assert bound == pytest.approx(float(th.linalg.svdvals(layer.weight.detach().double())[0]), rel=1e-12)
    _, _, vh = th.linalg.svd(layer.weight.detach())
    x = th.randn(1, 3)
    assert empirical_lipschitz(layer, x, x + 0.1 * vh[:1]) == pytest.approx(bound, rel=1e-5)
    # Random directions in 3-d come close to the top singular direction.
    x, y = random_pairs(20_000, 3, seed=4)
    assert empirical_lipschitz(layer, x, y) > 0.97 * bound


def test_certificate_uses_exact_norm_not_power_iteration_estimate():
    th.manual_seed(4)
    layer = LipschitzLinear(20, 20, scale=1.0, n_power_iterations=1)
    layer.eval()
    exact = float(th.linalg.matrix_norm(layer.effective_weight().double(), ord=2))
    assert certified_lipschitz(layer) == pytest.approx(exact)
    # With a single power iteration from a random start the estimate is below σ_max: the normalised
    # weight has norm above 1, and the certificate says so instead of reporting the target 1.0.
    assert exact > 1.0


def test_certified_lipschitz_takes_no_power_iteration_step():
    net = LipschitzMLP(4, 2, net_arch=[8]).train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    certified_lipschitz(net)
    assert net.training
    for key, value in net.state_dict().items():
        assert th.equal(value, before[key]), key


def test_scaled_tanh_multiplies_bound_by_max_scale():
    net = LipschitzMLP(3, 2, net_arch=[16], lipschitz=1.0, squash_output=True, output_scale=[0.5, 2.0])
    inner = certified_lipschitz(nn.Sequential(*list(net)[:-1]))
    assert certified_lipschitz(net) == pytest.approx(2.0 * inner)
    out = net(th.full((1, 3), 100.0))
    assert (out.abs() <= th.tensor([0.5, 2.0])).all()
    assert certified_lipschitz(ScaledTanh([1.0, -3.0])) == 3.0


def test_sb3_actor_is_certifiable():
    model = TD3("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [16, 16]}, device="cpu")
    bound = certified_lipschitz(model.actor.mu)
    weights = [m.weight for m in model.actor.mu if isinstance(m, nn.Linear)]
    assert bound == pytest.approx(math.prod(float(th.linalg.svdvals(w.double())[0]) for w in weights))


@pytest.mark.parametrize("layer", [nn.LayerNorm(8), nn.BatchNorm1d(8), nn.Conv1d(1, 1, 3)])
def test_uncertifiable_layers_raise_naming_the_layer(layer):
    net = nn.Sequential(nn.Linear(8, 8), layer, nn.ReLU())
    with pytest.raises(TypeError, match=rf"layer 'Sequential\.1' \({type(layer).__name__}\)"):
        certified_lipschitz(net)


def test_activation_constants_bound_the_derivative():
    x = th.linspace(-10, 10, 200_001, dtype=th.float64, requires_grad=True)
    for module, constant in [
        (nn.SiLU(), SILU_LIPSCHITZ),
        (nn.GELU(), GELU_LIPSCHITZ),
        (nn.Sigmoid(), 0.25),
        (nn.ELU(alpha=0.5), 1.0),
        (nn.LeakyReLU(0.01), 1.0),
    ]:
        (grad,) = th.autograd.grad(module(x).sum(), x)
        assert grad.abs().max().item() <= constant
        assert grad.abs().max().item() > constant - 1e-3
    # The two irrational constants against their closed forms.
    silu_max = -optimize.minimize_scalar(
        lambda t: -(special.expit(t) * (1 + t * (1 - special.expit(t)))), bounds=(0, 5), method="bounded"
    ).fun
    assert SILU_LIPSCHITZ >= silu_max > SILU_LIPSCHITZ - 1e-4
    gelu_max = special.ndtr(np.sqrt(2)) + np.sqrt(2) * np.exp(-1) / np.sqrt(2 * np.pi)
    assert GELU_LIPSCHITZ >= gelu_max > GELU_LIPSCHITZ - 1e-4


def test_bad_input():
    with pytest.raises(ValueError, match="lipschitz must be a finite number > 0, got -1"):
        LipschitzMLP(2, 2, lipschitz=-1)
    with pytest.raises(ValueError, match="activation_fn=SiLU is not 1-Lipschitz"):
        LipschitzMLP(2, 2, activation_fn=nn.SiLU)
    with pytest.raises(TypeError, match="expects a torch.nn.Module"):
        certified_lipschitz(np.eye(2))
    with pytest.raises(TypeError, match="Softmax is not an activation"):
        activation_lipschitz(nn.Softmax(dim=-1))
    with pytest.raises(ValueError, match=r"shape \(N, d\)"):
        empirical_lipschitz(nn.Linear(2, 2), th.zeros(3, 2), th.zeros(2, 2))


@pytest.mark.parametrize("training", [True, False])
def test_lipschitz_linear_equals_torch_spectral_norm(training):
    """The layer computes torch's spectral normalisation itself (for speed): same outputs, gradients and
    power-iteration vectors as ``scale · spectral_norm(nn.Linear)`` from the same state."""
    th.manual_seed(5)
    layer = LipschitzLinear(5, 4, scale=2.0, n_power_iterations=1)
    reference = nn.utils.parametrizations.spectral_norm(nn.Linear(5, 4), n_power_iterations=1)
    normaliser = reference.parametrizations.weight[0]
    with th.no_grad():
        reference.parametrizations.weight.original.copy_(layer.weight)
        reference.bias.copy_(layer.bias)
        normaliser._u.copy_(layer._u)
        normaliser._v.copy_(layer._v)
    layer.train(training)
    reference.train(training)
    x = th.randn(8, 5)
    for _ in range(3):  # several forwards: the vectors move in training mode only
        out, expected = layer(x), 2.0 * reference(x)
        th.testing.assert_close(out, expected)
    (out**2).sum().backward()
    (expected**2).sum().backward()
    th.testing.assert_close(layer.weight.grad, reference.parametrizations.weight.original.grad)
    th.testing.assert_close(layer.bias.grad, reference.bias.grad)
    th.testing.assert_close(layer._u, normaliser._u)
    th.testing.assert_close(layer._v, normaliser._v)


@pytest.mark.parametrize("training", [True, False])
def test_lipschitz_linear_no_grad_path_applies_the_same_function(training):
    """Without autograd (acting, target values) the layer takes a fused ``addmm`` path: the same outputs
    as the differentiable path, for 2-d and batched 3-d inputs, and the same power-iteration step."""
    th.manual_seed(6)
    layer = LipschitzLinear(7, 5, scale=1.3).train(training)
    twin = LipschitzLinear(7, 5, scale=1.3).train(training)
    twin.load_state_dict(layer.state_dict())
    x = th.randn(9, 7)
    with th.no_grad():
        fast = layer(x)
    slow = twin(x).detach()
    th.testing.assert_close(fast, slow)
    th.testing.assert_close(layer._u, twin._u)
    with th.no_grad():
        batched = layer.eval()(x.reshape(3, 3, 7))
        th.testing.assert_close(batched.reshape(9, 5), layer(x))


def test_lipschitz_linear_starts_as_rescaled_linear():
    """At initialisation the layer is nn.Linear times scale/σ̂, bias included: the same ReLU sign pattern,
    so spectral normalisation does not switch off the units whose bias outweighs the shrunk weight."""
    th.manual_seed(3)
    reference = nn.Linear(3, 256)
    th.manual_seed(3)
    layer = LipschitzLinear(3, 256, scale=1.7).eval()
    th.testing.assert_close(layer.weight, reference.weight)  # nn.Linear's draw, then u and v
    sigma = float(th.dot(layer._u, th.mv(layer.weight, layer._v)))
    x = th.randn(500, 3) * th.tensor([1.0, 1.0, 8.0])  # Pendulum-like scales
    with th.no_grad():
        out, expected = layer(x), reference(x) * (1.7 / sigma)
    th.testing.assert_close(out, expected)
    assert th.equal(out > 0, expected > 0)


# ---------------------------------------------------------------- convolutions (issue 24, images)
CONVS = [
    {"kernel_size": 3},
    {"kernel_size": 3, "padding": 1},
    {"kernel_size": 8, "stride": 4},  # NatureCNN's layers
    {"kernel_size": 4, "stride": 2},
    {"kernel_size": 3, "dilation": 2},
    {"kernel_size": (3, 2), "stride": (1, 2)},
    {"kernel_size": 3, "padding": 1, "groups": 2},
]


@pytest.mark.parametrize("kwargs", CONVS)
def test_conv_bound_dominates_the_exact_operator_norm(kwargs):
    th.manual_seed(0)
    conv = nn.Conv2d(4, 6, **kwargs)
    bound = conv2d_lipschitz(conv)
    exact = conv2d_operator_norm(conv, (4, 21, 19), n_iterations=300)
    assert exact <= bound * (1 + 1e-6)
    assert bound <= 3.0 * exact  # not vacuous: within the √(kh·kw) worst case here


@pytest.mark.parametrize("kwargs", [{"kernel_size": 1}, {"kernel_size": 2, "stride": 2}])
def test_conv_bound_is_exact_without_overlapping_patches(kwargs):
    th.manual_seed(1)
    conv = nn.Conv2d(3, 5, **kwargs)
    exact = conv2d_operator_norm(conv, (3, 16, 16), n_iterations=300)
    assert conv2d_lipschitz(conv) == pytest.approx(exact, rel=1e-4)


def test_a_convolutional_network_bound_dominates_its_empirical_ratio_and_natures_cnn_is_certified():
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import NatureCNN

    from lipsafe.lsdpg.policies import features_extractor_lipschitz

    th.manual_seed(2)
    net = nn.Sequential(
        nn.Conv2d(3, 8, 3, stride=2), nn.ReLU(), nn.Conv2d(8, 4, 3), nn.Flatten(), nn.Linear(4 * 4 * 4, 2)
    )
    x, y = th.rand(64, 3, 13, 13), th.rand(64, 3, 13, 13)
    ratio = empirical_lipschitz(lambda v: net(v.reshape(-1, 3, 13, 13)), x.flatten(1), y.flatten(1))
    assert 0 < ratio <= certified_lipschitz(net)
    extractor = NatureCNN(spaces.Box(0, 255, (3, 36, 36), np.uint8), features_dim=16)
    expected = certified_lipschitz(extractor.cnn) * certified_lipschitz(extractor.linear)
    assert features_extractor_lipschitz(extractor) == pytest.approx(expected) and expected > 0


def test_a_reflecting_convolution_is_refused():
    with pytest.raises(TypeError, match="padding_mode='reflect': use 'zeros'"):
        conv2d_lipschitz(nn.Conv2d(1, 1, 3, padding=1, padding_mode="reflect"))


def test_product_budget_starts_as_the_unconstrained_mlp():
    """Below its bound a ``budget="product"`` network is nn.Linear's MLP itself: same outputs as the
    same weights in plain layers, no factor, and a certificate equal to the product of the exact norms."""
    th.manual_seed(6)
    net = LipschitzMLP(4, 2, net_arch=[16, 16], lipschitz=50.0, budget="product").eval()
    plain = nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Linear(16, 2))
    for layer, twin in zip(net._linears(), [m for m in plain if isinstance(m, nn.Linear)], strict=True):
        twin.load_state_dict({"weight": layer.weight, "bias": layer.bias})
    x = th.randn(64, 4)
    assert float(net.product_factor()) == 1.0
    th.testing.assert_close(net(x), plain(x))
    assert math.isclose(net.certified_lipschitz(), certified_lipschitz(plain), rel_tol=1e-9)


@pytest.mark.parametrize("lipschitz", [0.3, 2.0])
def test_product_budget_holds_only_the_product(lipschitz):
    """When the product of the norms exceeds the bound every weight is shrunk by the same factor: the
    certificate is the bound (up to the power iteration's estimate), dominates the measured ratio, and
    the layers keep their own unequal norms."""
    th.manual_seed(7)
    net = LipschitzMLP(5, 3, net_arch=[32, 32], lipschitz=lipschitz, squash_output=True, budget="product")
    for layer in net._linears():
        with th.no_grad():
            layer.weight.mul_(4.0)  # product ≈ 64 × SB3's: the bound binds
        layer.power_iteration(200)
    net.eval()
    bound = net.certified_lipschitz()
    assert float(net.product_factor()) < 1.0
    assert math.isclose(bound, lipschitz, rel_tol=1e-4)
    x, y = random_pairs(20_000, 5)
    assert empirical_lipschitz(net, x, y) <= bound * (1 + 1e-6)
    norms = [float(th.linalg.matrix_norm(w, ord=2)) for w in net.applied_weights()]
    assert max(norms) / min(norms) > 1.5  # unlike budget="layer", where every norm is L^(1/3)
    assert math.isclose(math.prod(norms), bound, rel_tol=1e-6)  # float32 weights, float64 norms


def test_product_budget_gradient_flows_through_the_factor():
    """The factor is differentiable (as spectral normalisation's σ̂): a loss that rewards steepness pulls
    on every weight through it, and gradient descent cannot push the certificate past the bound."""
    th.manual_seed(8)
    net = LipschitzMLP(2, 1, net_arch=[64, 64], lipschitz=3.0, squash_output=True, output_scale=2.0, budget="product")
    fit_steep_target(net)
    bound = certified_lipschitz(net)
    # output_scale · lipschitz, and the slack of one power-iteration step per update (budget="layer"
    # ends at 6.63 here: both lag the weights Adam moves)
    assert bound <= 2.0 * 3.0 * 1.2
    x, y = random_pairs(20_000, 2, seed=3)
    assert empirical_lipschitz(net, x, y) <= bound * (1 + 1e-6)


def test_budget_bad_input():
    with pytest.raises(ValueError, match=r"budget must be one of \('layer', 'product'\), got 'sum'"):
        LipschitzMLP(2, 2, budget="sum")
    with pytest.raises(ValueError, match="scale=2.0 needs normalise=True"):
        LipschitzLinear(2, 2, scale=2.0, normalise=False)


def test_an_lsdpg_actor_on_the_product_budget_saves_loads_and_reports_its_bound(tmp_path):
    from lipsafe import LSDPG

    kwargs = {"net_arch": [16, 16], "lipschitz_actor": 5.0, "lipschitz_budget": "product"}
    model = LSDPG("MlpPolicy", "Pendulum-v1", policy_kwargs=kwargs, learning_starts=20, batch_size=16, seed=0)
    model.learn(60)
    assert model.actor.mu.budget == "product" and model.actor.certified_lipschitz() <= 5.0 * 1.2
    model.save(tmp_path / "m")
    loaded = LSDPG.load(tmp_path / "m")
    assert loaded.actor.mu.budget == "product"
    obs = np.random.default_rng(0).uniform(-1, 1, (8, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert loaded.actor.certified_lipschitz() == model.actor.certified_lipschitz()
