import pytest
import torch

from defnet_core.config import ConfigError
from defnet_core.models.vae import (AdaptiveMargin, ResNetVAE, VAEConfig, action_loss, kl_divergence,
                                    latent_distances, reconstruction_loss, vae_pair_loss)

TINY = VAEConfig(image_size=32, latent_dim=4, widths=(4, 8), fc_dim=16)


def test_shapes_at_tiny_width_and_any_input_size():
    vae = ResNetVAE(TINY)
    out = vae(torch.rand(3, 200, 200) * 0.03)
    assert out.target.shape == out.recon.shape == (3, 1, 32, 32)
    assert out.mean.shape == out.logvar.shape == (3, 4)
    assert 0 <= float(out.recon.detach().min()) and float(out.recon.detach().max()) <= 1
    vae.eval()
    assert vae.decode_to_height_maps(torch.zeros(2, 4), size=200).shape == (2, 200, 200)
    mean, logvar = vae.encode(torch.rand(2, 1, 50, 50) * 0.03)
    assert mean.shape == (2, 4)


def test_preprocess_normalises_by_max_height_and_clips():
    vae = ResNetVAE(VAEConfig(image_size=32, widths=(4, 8), max_height_m=0.04))
    x = torch.full((1, 32, 32), 0.01)
    x[0, 0, 0] = 0.2  # above max_height_m: clipped to 1
    target = vae.preprocess(x)
    assert float(target[0, 0, 1, 1]) == pytest.approx(0.25)
    assert float(target[0, 0, 0, 0]) == 1.0


def test_bad_inputs_are_named():
    vae = ResNetVAE(TINY)
    with pytest.raises(ValueError, match="NaN"):
        vae.encode(torch.full((1, 32, 32), float("nan")))
    with pytest.raises(ValueError, match=r"\(B, 4\)"):
        vae.decode(torch.zeros(1, 5))
    with pytest.raises(ConfigError, match="image_size"):
        VAEConfig(image_size=100)
    with pytest.raises(ConfigError, match="widths"):
        VAEConfig(image_size=32, widths=(4, 4, 4, 4, 4))
    with pytest.raises(ConfigError, match="beta"):
        VAEConfig(beta=-1.0)


def test_action_term_by_hand():
    mean1 = torch.tensor([[0.0, 0.0], [0.0, 0.0]])
    mean2 = torch.tensor([[1.0, 2.0], [0.5, 0.0]])
    d = latent_distances(mean1, mean2)  # L1: 3 and 0.5
    assert d.tolist() == [3.0, 0.5]
    # a = 1 with d > d_m: nothing; a = 0: d itself
    assert float(action_loss(d[:1], torch.tensor([1.0]), margin=2.0)) == 0.0
    assert float(action_loss(d[:1], torch.tensor([0.0]), margin=2.0)) == 3.0
    # a = 1 with d < d_m: d_m - d = 1.5; mean over the two pairs of (0 for pair 1 as action, 1.5)
    assert float(action_loss(d, torch.tensor([1.0, 1.0]), margin=2.0)) == pytest.approx(0.75)
    # mixed: pair 1 no-action (3), pair 2 action under margin (1.5) -> mean 2.25
    assert float(action_loss(d, torch.tensor([0.0, 1.0]), margin=2.0)) == pytest.approx(2.25)


def test_reconstruction_and_kl_by_hand():
    target = torch.zeros(2, 1, 2, 2)
    recon = torch.full((2, 1, 2, 2), 0.5)
    assert float(reconstruction_loss(recon, target)) == pytest.approx(0.5 * 4 * 0.25)
    assert float(kl_divergence(torch.zeros(3, 4), torch.zeros(3, 4))) == 0.0
    # one dimension with mean 1, variance 1: KL = 0.5
    assert float(kl_divergence(torch.tensor([[1.0, 0.0]]), torch.zeros(1, 2))) == pytest.approx(0.5)


def test_pair_loss_combines_like_the_paper():
    config = VAEConfig(image_size=32, latent_dim=4, widths=(4, 8), fc_dim=16, beta=0.5, alpha=10.0)
    vae = ResNetVAE(config).eval()
    x1, x2 = torch.rand(4, 32, 32) * 0.03, torch.rand(4, 32, 32) * 0.03
    flags = torch.tensor([1.0, 0.0, 1.0, 0.0])
    out1, out2 = vae(x1), vae(x2)
    loss = vae_pair_loss(out1, out2, flags, config, margin=0.3)
    expected = (0.5 * (reconstruction_loss(out1.recon, out1.target) + reconstruction_loss(out2.recon, out2.target))
                + 0.5 * 0.5 * (kl_divergence(out1.mean, out1.logvar) + kl_divergence(out2.mean, out2.logvar))
                + 10.0 * action_loss(latent_distances(out1.mean, out2.mean), flags, 0.3))
    assert loss.total.item() == pytest.approx(expected.item(), rel=1e-6)
    assert loss.distances.shape == (4,) and not loss.distances.requires_grad
    loss.total.backward()  # differentiable end to end


def test_adaptive_margin_grows_every_fifth_epoch_while_gap_not_positive():
    margin = AdaptiveMargin()
    overlapping = (torch.tensor([0.5, 1.0, 2.0, 0.2, 0.4, 1.5]), torch.tensor([1, 1, 1, 0, 0, 0]))
    for epoch in range(1, 11):
        margin.observe(*overlapping)
        value = margin.end_epoch()
        # action minimum 0.5 < no-action maximum 1.5: the gap is <= 0, so it grows at epochs 5 and 10
        assert value == pytest.approx(0.1 * (epoch // 5))
    assert margin.last_gap == pytest.approx(0.5 - 1.5)

    # once action pairs are farther than every no-action pair the margin stays
    for _ in range(5):
        margin.observe(torch.tensor([3.0, 4.0, 0.1, 0.2]), torch.tensor([1, 1, 0, 0]))
        margin.end_epoch()
    assert margin.value == pytest.approx(0.2)
    assert margin.last_gap == pytest.approx(3.0 - 0.2)


def test_adaptive_margin_tail_percentile_ignores_outliers_and_state_round_trips():
    margin = AdaptiveMargin(every_epochs=1, tail_percentile=10.0)
    action = torch.cat([torch.tensor([0.0]), torch.full((99,), 5.0)])  # one outlier action pair at 0
    margin.observe(action, torch.ones(100))
    margin.observe(torch.full((100,), 1.0), torch.zeros(100))
    # 10th percentile of the action distances is 5: the median of those <= 5 is 5; gap = 5 - 1 > 0
    assert margin.gap() == pytest.approx(4.0)
    assert margin.end_epoch() == 0.0
    restored = AdaptiveMargin.from_state_dict(margin.state_dict())
    assert restored.state_dict() == margin.state_dict()
    # an epoch without no-action pairs has no gap and never grows the margin
    restored.observe(torch.tensor([0.1]), torch.tensor([1]))
    assert restored.end_epoch() == 0.0 and restored.last_gap is None


def test_tiny_vae_learns_to_reconstruct_and_separate_an_action_pair():
    config = VAEConfig(image_size=32, latent_dim=4, widths=(8, 16), fc_dim=32, beta=0.01, alpha=1.0)
    vae = ResNetVAE(config)
    flat = torch.zeros(1, 32, 32)
    flat[0, 8:24, 8:24] = 0.01
    folded = torch.zeros(1, 32, 32)
    folded[0, 8:24, 8:16] = 0.02  # the right half folded onto the left: two layers
    x1, x2 = torch.cat([flat, flat]), torch.cat([folded, flat + 1e-4])
    flags = torch.tensor([1.0, 0.0])  # (flat -> folded) is an action, (flat -> flat + noise) is not
    optimiser = torch.optim.Adam(vae.parameters(), lr=3e-3)
    first = None
    for _ in range(80):
        loss = vae_pair_loss(vae(x1), vae(x2), flags, config, margin=1.0)
        optimiser.zero_grad()
        loss.total.backward()
        optimiser.step()
        first = first if first is not None else loss.recon.item()
    assert loss.recon.item() < first / 5
    vae.eval()
    with torch.no_grad():
        distances = latent_distances(vae.encode(x1)[0], vae.encode(x2)[0])
    assert distances[0] > 0.5 and distances[1] < distances[0] / 2
