import numpy as np
import pytest
import torch

from defnet_core.config import ConfigError
from defnet_core.models.flownet import FlowNet, FlowNetConfig, flip_averaged_flow, flow_folding_down, masked_epe_loss

TINY = FlowNetConfig(image_size=72, widths=(4, 4, 8, 8, 8))


def test_shapes_at_tiny_width_and_full_size():
    assert FlowNet(TINY)(torch.rand(2, 2, 72, 72) * 0.03).shape == (2, 2, 72, 72)
    tiny_200 = FlowNet(FlowNetConfig(widths=(2, 2, 2, 2, 2)))
    assert tiny_200(torch.rand(1, 2, 200, 200) * 0.03).shape == (1, 2, 200, 200)
    with pytest.raises(ValueError, match=r"\(B, 2, 72, 72\)"):
        FlowNet(TINY)(torch.zeros(1, 2, 64, 64))
    with pytest.raises(ConfigError, match="image_size"):
        FlowNetConfig(image_size=128)
    with pytest.raises(ConfigError, match="widths"):
        FlowNetConfig(widths=(8, 16, 32))


def test_masked_epe_by_hand_on_2x2():
    target = torch.zeros(1, 2, 2, 2)
    target[0, :, 0, 0] = torch.tensor([3.0, 4.0])  # masked pixel, prediction 0: error 5
    target[0, :, 0, 1] = torch.tensor([1.0, 0.0])  # masked pixel, prediction (1, 1): error 1
    pred = torch.zeros(1, 2, 2, 2)
    pred[0, :, 0, 1] = torch.tensor([1.0, 1.0])
    pred[0, :, 1, 1] = torch.tensor([100.0, 100.0])  # off the mask: ignored
    mask = torch.tensor([[[1.0, 1.0], [0.0, 0.0]]])
    assert float(masked_epe_loss(pred, target, mask)) == pytest.approx((5.0 + 1.0) / 2)
    # batch mean of per-image means
    two = masked_epe_loss(torch.cat([pred, target]), torch.cat([target, target]), torch.cat([mask, mask]))
    assert float(two) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="empty flow mask"):
        masked_epe_loss(pred, target, torch.zeros(1, 2, 2))
    # weighted by 1 + |gt| / 5: 2 on the (3, 4) pixel, 1.2 on the (1, 0) one: (2 * 5 + 1.2 * 1) / 3.2
    assert float(masked_epe_loss(pred, target, mask, motion_weight_px=5.0)) == pytest.approx(3.5)
    assert float(masked_epe_loss(pred, target, mask, motion_weight_px=0.0)) == pytest.approx(3.0)
    with pytest.raises(ValueError, match=r"motion_weight_px must be finite and >= 0, got -1\.0"):
        masked_epe_loss(pred, target, mask, motion_weight_px=-1.0)


def _translated_pair(size: int, shift: tuple[int, int]):
    """A 'cloth' square moved by shift = (du, dv) pixels, its flow and mask."""
    current = np.zeros((size, size), np.float32)
    current[20:40, 15:35] = 0.01
    du, dv = shift
    goal = np.roll(np.roll(current, dv, axis=0), du, axis=1)
    mask = current > 0
    flow = np.zeros((2, size, size), np.float32)
    flow[0][mask], flow[1][mask] = du, dv
    return current, goal, flow, mask


def test_tiny_flownet_overfits_one_translation():
    current, goal, flow, mask = _translated_pair(72, (6, -4))
    x = torch.from_numpy(np.stack([current, goal]))[None]
    target, m = torch.from_numpy(flow)[None], torch.from_numpy(mask.astype(np.float32))[None]
    net = FlowNet(TINY)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = masked_epe_loss(net(x), target, m)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    # training-mode EPE (batch statistics: with one sample the running BN statistics lag behind)
    with torch.no_grad():
        final = masked_epe_loss(net(x), target, m).item()
    assert final < losses[0] / 10, (losses[0], final)


class ConstantFlow(torch.nn.Module):
    """A 'network' that answers (3, 4) px at every pixel, whatever it is shown."""

    def forward(self, pairs):
        flow = torch.zeros(len(pairs), 2, *pairs.shape[2:])
        flow[:, 0], flow[:, 1] = 3.0, 4.0
        return flow


def test_flip_averaging_by_hand_cancels_a_flow_that_ignores_the_images():
    # flipped back and negated along the flip: (3, 4), (-3, 4), (3, -4), (-3, -4); their mean is 0
    averaged = flip_averaged_flow(ConstantFlow(), torch.rand(2, 2, 8, 8))
    assert averaged.shape == (2, 2, 8, 8) and torch.allclose(averaged, torch.zeros_like(averaged))


class RowFlow(torch.nn.Module):
    """A 'network' whose flow is (its input's top-left height x 1000, the row index) px."""

    def forward(self, pairs):
        rows = torch.arange(pairs.shape[2], dtype=pairs.dtype).view(1, -1, 1).expand(len(pairs), -1, pairs.shape[3])
        return torch.stack([pairs[:, 0, :1, :1].expand_as(rows) * 1000, rows], dim=1)


def test_flow_folding_down_turns_the_pair_upside_down_for_a_fold_going_up():
    pairs = torch.zeros(1, 2, 4, 3)
    pairs[0, 0, 0, 0], pairs[0, 0, 3, 0] = 0.001, 0.002  # top-left 1 mm, bottom-left 2 mm
    down = flow_folding_down(RowFlow(), pairs, going_up=False)
    assert down[0, 0, 0, 0] == 1.0 and down[0, 1, :, 0].tolist() == [0.0, 1.0, 2.0, 3.0]  # the network's own
    up = flow_folding_down(RowFlow(), pairs, going_up=True)
    # the network saw the rows reversed: top-left 2 mm; its row index read back upside down and
    # negated along v: row r gets -(3 - r)
    assert up[0, 0, 0, 0] == 2.0 and up[0, 1, :, 0].tolist() == [-3.0, -2.0, -1.0, 0.0]


def test_flip_averaged_flow_of_a_mirrored_pair_is_the_mirrored_flow():
    torch.manual_seed(0)
    net = FlowNet(FlowNetConfig(image_size=72, widths=(2, 4, 4, 4, 4))).eval()
    pairs = torch.rand(3, 2, 72, 72) * 0.02
    with torch.no_grad():
        flow = flip_averaged_flow(net, pairs)
        mirrored_u = flip_averaged_flow(net, torch.flip(pairs, (3,)))
        mirrored_v = flip_averaged_flow(net, torch.flip(pairs, (2,)))
        plain = net(pairs)
    # mirroring the columns turns a move right into a move left: the u component changes sign
    torch.testing.assert_close(mirrored_u, torch.flip(flow, (3,)) * torch.tensor([-1.0, 1.0]).view(1, 2, 1, 1))
    torch.testing.assert_close(mirrored_v, torch.flip(flow, (2,)) * torch.tensor([1.0, -1.0]).view(1, 2, 1, 1))
    # the network alone is not equivariant: averaging changed its answer
    assert not torch.allclose(plain, flow, atol=1e-4)
