"""The networks are Continual World's (Keras): leaky ReLU slope 0.2, LayerNorm epsilon 1e-3,
Glorot-uniform kernels with zero biases; the distillation's kernel networks follow the trunk;
anything recorded before these constants existed is rebuilt with torch's defaults."""

from __future__ import annotations

import json
import math

import pytest
import torch
from torch import nn

from ecd_robot.config import TrainConfig
from ecd_robot.distill.kernels import RandomTrunk
from ecd_robot.policy import PolicyMeta, load_policy, resolve_policy
from ecd_robot.rl.network_constants import LEGACY_NETWORK
from ecd_robot.rl.networks import MultiHeadActor, MultiHeadCritic, NetworkSpec

CW10 = NetworkSpec(obs_dim=12, action_dim=4, num_tasks=10)


def trunk_parameters(in_dim: int, width: int = 256, layers: int = 4) -> int:
    """Dense + LayerNorm (scale and offset), then Dense layers."""
    return in_dim * width + width + 2 * width + (layers - 1) * (width * width + width)


def test_the_networks_use_continual_worlds_constants_and_parameter_counts():
    torch.manual_seed(0)
    actor, critic = MultiHeadActor(CW10), MultiHeadCritic(CW10)
    for net in (actor, critic):
        norms = [m for m in net.modules() if isinstance(m, nn.LayerNorm)]
        slopes = [m.negative_slope for m in net.modules() if isinstance(m, nn.LeakyReLU)]
        assert [m.eps for m in norms] == [1e-3]
        assert slopes == [0.2, 0.2, 0.2]
        for layer in (m for m in net.modules() if isinstance(m, nn.Linear)):
            fan_out, fan_in = layer.weight.shape
            bound = math.sqrt(6.0 / (fan_in + fan_out))  # Glorot-uniform's limit
            assert torch.all(layer.bias == 0)
            assert layer.weight.abs().max() <= bound
            assert layer.weight.abs().max() > 0.9 * bound  # uniform up to it, not narrower
    heads = 2 * (256 * 4 * 10 + 4 * 10)  # mu and log sigma, 4 actions x 10 tasks
    assert sum(p.numel() for p in actor.parameters()) == trunk_parameters(12) + heads
    critic_heads = 256 * 10 + 10
    assert sum(p.numel() for p in critic.parameters()) == trunk_parameters(16) + critic_heads


def test_the_distillations_kernel_networks_follow_the_trunk():
    net = RandomTrunk(12, 64, 4, torch.Generator().manual_seed(0))
    assert (net.leaky_slope, net.layer_norm_eps) == (0.2, 1e-3)
    x = torch.randn(5, 12)
    h = x @ net.weights[0] + net.biases[0]
    h = torch.tanh(nn.functional.layer_norm(h, h.shape[-1:], eps=1e-3))
    for w, b in zip(net.weights[1:], net.biases[1:], strict=True):
        h = nn.functional.leaky_relu(h @ w + b, 0.2)
    torch.testing.assert_close(net(x), h)


def test_a_spec_recorded_before_the_constants_rebuilds_torchs_defaults():
    meta = PolicyMeta(("push-v3",), "cw12", CW10, (0.0,) * 12, (1.0,) * 12)
    recorded = json.loads(meta.to_json())
    for name in LEGACY_NETWORK:
        del recorded["spec"][name]
    spec = PolicyMeta.from_json(json.dumps(recorded)).spec
    assert (spec.leaky_slope, spec.layer_norm_eps, spec.init) == (0.01, 1e-5, "torch")
    assert PolicyMeta.from_json(meta.to_json()).spec == CW10  # a new record keeps its own


def test_the_released_policy_keeps_the_network_it_was_trained_with():
    policy = load_policy(resolve_policy("policies/cw10-ecd"))
    slopes = {m.negative_slope for m in policy.actor.modules() if isinstance(m, nn.LeakyReLU)}
    norms = {m.eps for m in policy.actor.modules() if isinstance(m, nn.LayerNorm)}
    assert slopes == {0.01} and norms == {1e-5}


def test_a_run_recorded_before_the_fields_resumes_as_it_began():
    recorded = TrainConfig().to_dict()
    for section, name in (("sac", "leaky_slope"), ("sac", "layer_norm_eps"),
                          ("sac", "network_init"), ("replay", "krr_reduction"),
                          ("replay", "ofss_reset_every")):  # fmt: skip
        del recorded[section][name]
    old = TrainConfig.from_record(recorded)
    assert (old.sac.leaky_slope, old.sac.layer_norm_eps, old.sac.network_init) == (
        0.01, 1e-5, "torch"
    )  # fmt: skip
    assert (old.replay.krr_reduction, old.replay.ofss_reset_every) == ("mean", 1)
    new = TrainConfig.from_record(TrainConfig().to_dict())
    assert (new.sac.leaky_slope, new.replay.krr_reduction) == (0.2, "sum")
    assert new.replay.ofss_reset_every == 15
    # A user's partial config means today's defaults, not the old behaviour.
    assert TrainConfig.from_dict({"seed": 3}).sac.leaky_slope == 0.2


@pytest.mark.parametrize(
    "field, value, message",
    [("leaky_slope", -0.1, "leaky_slope"), ("layer_norm_eps", 0.0, "layer_norm_eps"),
     ("network_init", "he", "network_init")],
)  # fmt: skip
def test_bad_network_constants_are_refused(field, value, message):
    from ecd_robot.errors import ConfigError

    config = TrainConfig.from_dict({"sac": {field: value}})
    with pytest.raises(ConfigError, match=message):
        config.validate()
