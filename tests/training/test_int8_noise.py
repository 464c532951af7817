"""The static-int8 encoder's own token errors, recorded on training frames as noise for head training."""

import numpy as np
import pytest
import torch

from training.int8_noise import int8_error_bank
from export.quantize import quantize_static_encoder
from export.sessions import check_session
from export.calibration import Frames
from export.graphs import export_encoder
from export.settings import QuantizationConfig
from configs.errors import UserError
from tests.conftest import tiny_policy


@pytest.fixture(scope="module")
def samples():
    """Eight samples of four smooth 64x64 views (images with structure, not noise) and two goals."""
    rng = np.random.default_rng(0)
    coarse = rng.integers(0, 256, (10, 4, 8, 8, 3)).astype(np.float32)
    views = np.kron(coarse, np.ones((1, 1, 8, 8, 1))).astype(np.uint8)
    return views[:8], views[8:], np.array([0, 0, 0, 0, 1, 1, 1, 1])


def test_the_bank_holds_the_centred_int8_error_of_training_views_only(samples, tmp_path):
    views, goals, goal_index = samples
    policy = tiny_policy("resnet18", seed=4)
    train = np.arange(6)  # samples 6 and 7 are held out: never calibrated on or measured
    bank = int8_error_bank(policy, views, goals, goal_index, train, QuantizationConfig(), calibrate=2, samples=3)
    assert (bank.calibration_samples, bank.error_samples, bank.method) == (2, 3, "minmax")
    assert bank.errors.shape == (3 * 4, *policy.config.token_shape[1:])  # one row per view image
    assert bank.errors.abs().max() > 0
    torch.testing.assert_close(bank.errors.mean(0), torch.zeros_like(bank.errors[0]), atol=1e-5, rtol=0)
    assert 0 < bank.rms(torch.ones(bank.errors.shape[1])) < 1

    # the rows are what lm-export's int8 encoder, calibrated on the same samples, gets wrong
    fp32 = export_encoder(policy, tmp_path / "encoder.onnx", 18)
    int8 = tmp_path / "encoder.int8.onnx"
    quantize_static_encoder(fp32, int8, Frames(views[[0, 3]], goals[goal_index[[0, 3]]], "test"), "minmax", 8)
    measured = [1, 4, 5]  # spread over the samples that were not calibrated on
    quantized, reference = check_session(int8, 0, int8=True), check_session(fp32, 0)
    error = np.concatenate([quantized.run(None, {"views": views[i]})[0] - reference.run(None, {"views": views[i]})[0]
                            for i in measured])
    np.testing.assert_allclose(bank.errors.numpy(), error - error.mean(0), atol=1e-5)


def test_draw_gives_one_bank_row_per_view():
    errors = torch.arange(5, dtype=torch.float32).view(5, 1, 1, 1).expand(5, 2, 1, 1).contiguous()
    from training.int8_noise import ErrorBank

    bank = ErrorBank(errors, 1, 5, "minmax")
    torch.manual_seed(0)
    drawn = bank.draw(torch.zeros(3, 4, 2, 1, 1))
    assert drawn.shape == (3, 4, 2, 1, 1)
    rows = drawn[..., 0, 0, 0].flatten()
    assert set(rows.tolist()) <= set(range(5)) and len(set(rows.tolist())) > 1
    assert torch.equal(drawn[..., 0, 0, 0], drawn[..., 1, 0, 0])  # a whole row, not mixed elements


def test_the_bank_is_refused_for_encoders_lm_export_does_not_quantize_statically(samples):
    views, goals, goal_index = samples
    with pytest.raises(UserError, match="drop --int8-noise"):
        int8_error_bank(tiny_policy("dinov2-s"), views, goals, goal_index, np.arange(6), QuantizationConfig())
