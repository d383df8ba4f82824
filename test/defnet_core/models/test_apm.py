import pytest
import torch

from defnet_core.config import ConfigError
from defnet_core.models.apm import APM, APMConfig, apm_loss, denormalise_action, normalise_action


def test_shapes_and_normalisation_round_trip():
    apm = APM(APMConfig(latent_dim=3, hidden=(8,))).eval()
    out = apm(torch.zeros(5, 3), torch.ones(5, 3)).detach()
    assert out.shape == (5, 4) and float(out.min()) >= 0 and float(out.max()) <= 1
    assert apm.predict_pixels(torch.zeros(2, 3), torch.zeros(2, 3)).shape == (2, 2, 2)
    uv = torch.tensor([[[0.0, 199.0], [99.5, 49.75]]])
    assert normalise_action(uv, 200).tolist() == [[0.0, 1.0, 0.5, 0.25]]
    torch.testing.assert_close(denormalise_action(normalise_action(uv, 200), 200), uv)
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        apm(torch.zeros(1, 4), torch.zeros(1, 4))
    with pytest.raises(ConfigError, match="dropout"):
        APMConfig(dropout=1.5)


def test_tiny_apm_fits_two_transitions():
    apm = APM(APMConfig(latent_dim=2, hidden=(16,), dropout=0.0))
    z1 = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    z2 = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    target = normalise_action(torch.tensor([[[20.0, 30.0], [150.0, 30.0]], [[150.0, 40.0], [150.0, 180.0]]]), 200)
    optimiser = torch.optim.Adam(apm.parameters(), lr=1e-2)
    first = apm_loss(apm(z1, z2), target).item()
    for _ in range(300):
        loss = apm_loss(apm(z1, z2), target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert loss.item() < first / 100
