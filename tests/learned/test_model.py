"""The dense retriever's parts: FFT correlation, turned templates, a training step, weights round trip,
and the offline-weights errors."""

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from satsfm.errors import SatsfmError
from satsfm.learned.config import RetrievalModelConfig
from satsfm.learned.model import Encoder, Retriever, SatelliteSpectra, correlate, nll_loss, template_radius

TINY = dataclasses.replace(RetrievalModelConfig(), feature_dim=8, headings=8)


def test_fft_correlation_of_the_quarter_turned_templates_equals_direct_correlation():
    """Templates of the first quarter's headings against satellite features, equal (1e-9) to each heading's
    own canvas correlated directly, on a satellite that is not square."""
    torch.manual_seed(0)
    model = Retriever(dataclasses.replace(TINY, pretrained=False)).double().eval()
    gen = torch.Generator().manual_seed(0)
    bev = torch.rand(2, 3, 64, 64, generator=gen, dtype=torch.float64)
    bev_valid = torch.rand(2, 64, 64, generator=gen) > 0.2
    satellite = torch.randn(2, TINY.feature_dim, 30, 23, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        base, _ = model.templates(bev, bev_valid)
        every, _ = model.templates(bev, bev_valid, every_heading=True)
        radius = every.shape[-1] // 2
        direct = torch.stack([F.conv2d(satellite[b : b + 1], every[b], padding=radius)[0] for b in range(2)])
        assert base.shape[1] == TINY.headings // 4
        assert torch.allclose(correlate(SatelliteSpectra.of(satellite, radius), base), direct, atol=1e-9)


def test_a_bev_feature_ahead_of_the_camera_lands_ahead_at_each_heading():
    """One lit BEV cell 10 m ahead: on the heading-90 canvas (looking east) it lies 10 m east of the centre,
    on heading 180's 10 m south."""
    torch.manual_seed(0)
    model = Retriever(dataclasses.replace(TINY, pretrained=False, headings=4))
    conf, res = model.conf, model.conf.feature_resolution_m
    h, w = int((conf.bev_far_m - conf.bev_near_m) / res), int(2 * conf.bev_half_width_m / res)
    features = torch.zeros(1, conf.feature_dim, h, w)
    row, col = int((conf.bev_far_m - 10.0) / res), w // 2  # the cell's centre: 10 +- 1 m ahead, 1 m right
    features[0, 0, row, col] = 1.0
    model.bev_encoder.forward = lambda rgb: features  # only the turning is under test here
    turned, _ = model.templates(torch.zeros(1, 3, 4 * h, 4 * w), torch.ones(1, 4 * h, 4 * w, dtype=torch.bool),
                                every_heading=True)  # fmt: skip
    radius = template_radius(conf)
    for heading_index, (east_m, north_m) in enumerate([(1.0, 11.0), (11.0, -1.0), (-1.0, -11.0), (-11.0, 1.0)]):
        canvas = turned[0, heading_index, 0]
        v, u = np.unravel_index(int(canvas.argmax()), canvas.shape)
        assert (u - radius) * res == pytest.approx(east_m, abs=res) and (radius - v) * res == pytest.approx(
            north_m, abs=res
        )


def test_a_training_step_lowers_the_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    model = Retriever(TINY)
    gen = torch.Generator().manual_seed(1)
    bev, satellite = torch.rand(2, 3, 64, 64, generator=gen), torch.rand(2, 3, 96, 96, generator=gen)
    satellite[1] = satellite[0]
    bev_valid = torch.ones(2, 64, 64, dtype=torch.bool)
    targets = (torch.ones(2, 96, 96, dtype=torch.bool), torch.tensor([9.0, 14.0]), torch.tensor([11.0, 6.0]),
               torch.tensor([45.0, 180.0]))  # fmt: skip
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(4):
        loss = nll_loss(model(bev, bev_valid, satellite), *targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 0.1


def test_saved_and_loaded_weights_give_the_same_embeddings(tmp_path):
    torch.manual_seed(0)
    model = Retriever(TINY).eval()
    rgb = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(2))
    save_file(model.state_dict(), tmp_path / "model.safetensors")
    again = Retriever(dataclasses.replace(TINY, pretrained=False)).eval()
    again.load_state_dict(load_file(tmp_path / "model.safetensors"))
    with torch.no_grad():
        assert torch.equal(model.satellite_encoder(rgb), again.satellite_encoder(rgb))
        assert torch.equal(model.bev_encoder(rgb), again.bev_encoder(rgb))


def test_pretrained_weights_that_are_not_there_are_a_one_line_error(tmp_path):
    with pytest.raises(SatsfmError, match="needs its weights file .*nothing is downloaded"):
        Encoder(dataclasses.replace(TINY, backbone="resnet18"))
    with pytest.raises(SatsfmError, match="not found"):
        Encoder(dataclasses.replace(TINY, backbone="resnet18", backbone_weights=str(tmp_path / "missing.pth")))
    with pytest.raises(SatsfmError, match="unknown timm backbone"):
        Encoder(dataclasses.replace(TINY, backbone="no_such_net", pretrained=False))


def test_a_timm_backbone_from_a_local_weights_file(tmp_path):
    """Any timm model by name, its weights from a file (here one written from a random initialisation)."""
    import timm

    torch.manual_seed(0)
    source = timm.create_model("resnet18", pretrained=False)
    save_file(source.state_dict(), tmp_path / "resnet18.safetensors")
    weights = str(tmp_path / "resnet18.safetensors")
    encoder = Encoder(dataclasses.replace(TINY, backbone="resnet18", backbone_weights=weights))
    assert torch.equal(encoder.backbone.net.conv1.weight, source.conv1.weight)
    assert encoder(torch.rand(1, 3, 64, 64)).shape == (1, TINY.feature_dim, 16, 16)


def test_headings_that_are_not_a_multiple_of_4_are_a_one_line_error():
    with pytest.raises(SatsfmError, match="multiple of 4"):
        dataclasses.replace(TINY, headings=6)
