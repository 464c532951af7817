import pytest
import torch

from policy import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from policy.resnet import ResNet18
from configs.errors import UserError
from tests.conftest import example_inputs, tiny_config, tiny_policy


def test_a_checkpoint_round_trips_with_its_config(tmp_path):
    policy = tiny_policy("resnet18", "bi", seed=4)
    path = save_checkpoint(policy, tmp_path / "ckpt.pt")
    data = torch.load(path, weights_only=True)
    assert data["format"] == CHECKPOINT_FORMAT and data["config"]["attention"] == "bi"
    loaded, config = load_checkpoint(path)
    assert config == policy.config
    assert not loaded.training
    inputs = example_inputs(policy)
    with torch.no_grad():
        assert torch.equal(loaded(*inputs), policy(*inputs))


def test_a_bare_data_parallel_state_dict_loads_with_the_architecture_given(tmp_path):
    policy = tiny_policy("resnet18", "bi", seed=5)
    path = tmp_path / "bare.pt"
    torch.save({f"module.{k}": v for k, v in policy.state_dict().items()}, path)
    loaded, config = load_checkpoint(path, config=tiny_config("resnet18", "bi"))
    assert config.attention == "bi"
    inputs = example_inputs(policy)
    with torch.no_grad():
        assert torch.equal(loaded(*inputs), policy(*inputs))


def test_a_state_dict_of_another_architecture_names_the_first_missing_and_unexpected_keys(tmp_path):
    path = tmp_path / "bi.pt"
    torch.save(tiny_policy("resnet18", "bi").state_dict(), path)
    with pytest.raises(UserError) as err:
        load_checkpoint(path, config=tiny_config("dinov2-s", "uni"))
    message = str(err.value)
    assert "missing (first: encoder.model.embeddings" in message
    assert "unexpected (first: encoder.conv1.weight)" in message


def test_a_shape_mismatch_is_one_line(tmp_path):
    policy = tiny_policy("gsam2-head")
    state = policy.state_dict()
    state["decoder.0.weight"] = torch.zeros(3, 3)
    path = tmp_path / "bad.pt"
    torch.save(state, path)
    with pytest.raises(UserError, match="size mismatch") as err:
        load_checkpoint(path, config=tiny_config("gsam2-head"))
    assert "\n" not in str(err.value)


def test_an_unknown_format_version_is_refused(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format": "lastmeter.policy/9", "config": {}, "state_dict": {}}, path)
    with pytest.raises(UserError, match="lastmeter.policy/9"):
        load_checkpoint(path)


def test_a_file_that_is_not_a_checkpoint_is_refused(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("hello")
    with pytest.raises(UserError, match="not a PyTorch checkpoint"):
        load_checkpoint(path)
    torch.save([1, 2, 3], path)
    with pytest.raises(UserError, match="holds a list"):
        load_checkpoint(path)


def test_a_missing_checkpoint_is_named(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_a_checkpoint_without_its_frozen_dinov2_needs_the_directory(tmp_path):
    policy = tiny_policy("dinov2-s", seed=6)
    path = save_checkpoint(policy, tmp_path / "light.pt", include_frozen_encoder=False)
    assert not any(k.startswith("encoder.") for k in torch.load(path, weights_only=True)["state_dict"])
    with pytest.raises(UserError, match="--dinov2-dir"):
        load_checkpoint(path)
    policy.encoder.model.save_pretrained(tmp_path / "dinov2")
    loaded, _ = load_checkpoint(path, dinov2_dir=tmp_path / "dinov2")
    inputs = example_inputs(policy)
    with torch.no_grad():
        assert torch.allclose(loaded(*inputs), policy(*inputs))


def test_a_state_dict_without_encoder_takes_torchvision_resnet_weights(tmp_path):
    policy = tiny_policy("resnet18", seed=7)
    torchvision_file = tmp_path / "resnet18-f37072fd.pth"
    full = ResNet18()
    full.load_state_dict({**full.state_dict(), **policy.encoder.state_dict()})
    torch.save(full.state_dict(), torchvision_file)
    head_only = tmp_path / "head_only.pt"
    torch.save({k: v for k, v in policy.state_dict().items() if not k.startswith("encoder.")}, head_only)
    with pytest.raises(UserError, match="--resnet-weights"):
        load_checkpoint(head_only, config=tiny_config("resnet18"))
    loaded, _ = load_checkpoint(head_only, config=tiny_config("resnet18"), resnet_weights=torchvision_file)
    inputs = example_inputs(policy)
    with torch.no_grad():
        assert torch.equal(loaded(*inputs), policy(*inputs))


def test_a_checkpoint_refuses_a_conflicting_architecture_but_takes_a_new_image_size(tmp_path):
    path = save_checkpoint(tiny_policy("resnet18", "uni"), tmp_path / "c.pt")
    with pytest.raises(UserError, match="attention='uni' but 'bi'"):
        load_checkpoint(path, config=tiny_config("resnet18", "bi"))
    _, config = load_checkpoint(path, image_size=(96, 128))
    assert config.image_size == (96, 128)


def test_a_state_dict_without_token_statistics_loads_with_identity_ones(tmp_path):
    # Research code's state_dicts (and lastmeter files before token statistics) lack them.
    policy = tiny_policy("resnet18", seed=6)
    path = tmp_path / "old.pt"
    torch.save({k: v for k, v in policy.state_dict().items() if not k.startswith("token_")}, path)
    loaded, _ = load_checkpoint(path, config=tiny_config("resnet18"))
    assert torch.equal(loaded.token_mean, torch.zeros(512)) and torch.equal(loaded.token_std, torch.ones(512))


def test_token_statistics_and_view_pooling_survive_a_round_trip(tmp_path):
    policy = tiny_policy("resnet18", pooling="view", seed=7)
    policy.set_token_statistics(2.0 + torch.randn(8, *policy.config.token_shape))
    loaded, config = load_checkpoint(save_checkpoint(policy, tmp_path / "c.pt"))
    assert config.pooling == "view"
    assert torch.equal(loaded.token_std, policy.token_std)
    inputs = example_inputs(policy)
    with torch.no_grad():
        assert torch.equal(loaded(*inputs), policy(*inputs))
