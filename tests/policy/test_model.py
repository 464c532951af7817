import pytest
import torch

from policy import HEADS, PolicyConfig, build_policy
from policy.model import panorama_tokens
from configs.errors import UserError
from tests.conftest import example_inputs, tiny_config, tiny_policy


def test_default_config_is_the_thesis_resnet18_uni_at_224():
    config = PolicyConfig()
    assert (config.encoder, config.attention, config.image_size) == ("resnet18", "uni", (224, 224))
    assert config.views == ("front", "left", "right", "back")
    assert config.token_shape == (4, 512, 7, 7)
    assert (config.num_heads, config.hidden_dim, config.decoder_layers) == (8, 1024, 5)


@pytest.mark.parametrize("encoder", ["resnet18", "dinov2-s", "gsam2-head"])
@pytest.mark.parametrize("attention", ["uni", "bi"])
def test_forward_gives_three_heads_of_three_classes(encoder, attention):
    policy = tiny_policy(encoder, attention)
    inputs = example_inputs(policy, batch=2)
    with torch.no_grad():
        logits = policy(*inputs)
    assert logits.shape == (2, len(HEADS), 3)
    assert torch.isfinite(logits).all()


@pytest.mark.parametrize("encoder", ["resnet18", "dinov2-s"])
def test_encoder_gives_tokens_of_the_configured_shape(encoder):
    policy = tiny_policy(encoder)
    current = example_inputs(policy, batch=2)[0]
    with torch.no_grad():
        tokens = policy.encode(current)
    assert tokens.shape == (2, *policy.config.token_shape)


def test_views_are_concatenated_along_width_into_one_panorama():
    # Two views of a 1x2 map: tokens run row by row across the whole panorama.
    tokens = torch.arange(2 * 1 * 1 * 2, dtype=torch.float32).view(1, 2, 1, 1, 2)  # (B, V, C, h, w)
    tokens = torch.cat([tokens, tokens + 100], dim=3)  # h = 2
    sequence = panorama_tokens(tokens)[0, :, 0].tolist()
    # row 0: view0 (0, 1), view1 (2, 3); row 1: view0 (100, 101), view1 (102, 103)
    assert sequence == [0, 1, 2, 3, 100, 101, 102, 103]


def test_uni_attention_has_one_branch_and_bi_has_two():
    uni = tiny_policy("gsam2-head", "uni")
    bi = tiny_policy("gsam2-head", "bi")
    assert isinstance(uni.attention.current_to_goal, torch.nn.MultiheadAttention)
    assert uni.attention.goal_to_current is None
    assert isinstance(bi.attention.goal_to_current, torch.nn.MultiheadAttention)
    assert bi.attention.current_to_goal.num_heads == 8


def test_goal_branch_changes_the_output_only_with_bi_attention():
    policy = tiny_policy("gsam2-head", "bi")
    inputs = example_inputs(policy)
    with torch.no_grad():
        before = policy(*inputs)
        policy.attention.goal_to_current.out_proj.bias.add_(1.0)
        after = policy(*inputs)
    assert not torch.allclose(before, after)


def test_decoder_is_five_linear_layers_with_1024_hidden_units():
    policy = build_policy(PolicyConfig(encoder="gsam2-head", object_box=False))
    linears = [m for m in policy.decoder if isinstance(m, torch.nn.Linear)]
    assert len(linears) == 5
    assert linears[0].in_features == 2 * 256
    assert [lin.out_features for lin in linears] == [1024, 1024, 1024, 1024, 9]


def test_images_are_normalised_inside_the_model():
    policy = tiny_policy("resnet18")
    images = torch.rand(2, 3, 64, 64)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        assert torch.allclose(policy.encode_images(images), policy.encoder((images - mean) / std))


def test_dinov2_is_frozen_and_stays_in_eval_mode_while_the_head_trains():
    policy = tiny_policy("dinov2-s")
    policy.train()
    assert not any(p.requires_grad for p in policy.encoder.parameters())
    assert not policy.encoder.model.training
    assert all(p.requires_grad for p in policy.decoder.parameters())


def test_dinov2_drops_the_cls_token():
    policy = tiny_policy("dinov2-s")
    images = torch.rand(1, 3, 28, 42)
    with torch.no_grad():
        hidden = policy.encoder.model(pixel_values=images).last_hidden_state
        tokens = policy.encoder(images)
    assert hidden.shape[1] == 1 + 2 * 3
    assert torch.allclose(tokens.flatten(2).transpose(1, 2), hidden[:, 1:])


def test_dinov2_loads_weights_from_a_local_hugging_face_directory(tmp_path):
    source = tiny_policy("dinov2-s", seed=1)
    source.encoder.model.save_pretrained(tmp_path / "dinov2-small")
    loaded = build_policy(tiny_config("dinov2-s"), dinov2_dir=tmp_path / "dinov2-small")
    for (name, a), b in zip(source.encoder.state_dict().items(), loaded.encoder.state_dict().values()):
        assert torch.equal(a, b), name


def test_dinov2_directory_with_another_depth_is_refused(tmp_path):
    tiny_policy("dinov2-s").encoder.model.save_pretrained(tmp_path / "d")
    with pytest.raises(UserError, match="dinov2_layers"):
        build_policy(tiny_config("dinov2-s", dinov2_layers=3), dinov2_dir=tmp_path / "d")


def test_a_directory_without_config_is_not_a_dinov2(tmp_path):
    with pytest.raises(UserError, match="not a Hugging Face model directory"):
        build_policy(tiny_config("dinov2-s"), dinov2_dir=tmp_path)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"encoder": "dinov2-s", "image_size": (30, 30)}, "multiple of 14"),
        ({"encoder": "resnet18", "image_size": (16, 16)}, "too small"),
        ({"encoder": "vgg"}, "unknown encoder"),
        ({"attention": "tri"}, "unknown attention"),
        ({"pooling": "max"}, "unknown pooling"),
        ({"num_heads": 7}, "cannot be split"),
    ],
)
def test_bad_architectures_are_refused_with_a_reason(kwargs, message):
    with pytest.raises(UserError, match=message):
        PolicyConfig(**kwargs)


def test_view_pooling_keeps_one_mean_per_camera():
    policy = build_policy(PolicyConfig(encoder="gsam2-head", pooling="view", object_box=False))
    assert policy.decoder[0].in_features == 2 * 256  # gsam2-head is one panorama: one "view"
    resnet = tiny_policy("resnet18", pooling="view")
    views = len(resnet.config.views)
    assert resnet.decoder[0].in_features == 2 * views * 512
    tokens = torch.randn(2, views, 512, 2, 3)
    per_view = resnet._pool(panorama_tokens(tokens), tokens.shape).view(2, views, 512)
    assert torch.allclose(per_view, tokens.mean(dim=(3, 4)), atol=1e-6)


def test_view_pooling_tells_apart_panoramas_that_panorama_pooling_cannot():
    # The same tokens seen by other cameras (the robot turned by 90 degrees) pool to the same
    # panorama mean: only per-view pooling keeps which camera saw what.
    tokens = torch.randn(1, 4, 512, 2, 2)
    turned = tokens[:, [1, 2, 3, 0]]
    panorama, view = tiny_policy("resnet18"), tiny_policy("resnet18", pooling="view")
    assert torch.allclose(panorama._pool(panorama_tokens(tokens), tokens.shape),
                          panorama._pool(panorama_tokens(turned), turned.shape), atol=1e-5)
    assert not torch.allclose(view._pool(panorama_tokens(tokens), tokens.shape),
                              view._pool(panorama_tokens(turned), turned.shape), atol=1e-3)


def test_token_statistics_standardise_the_heads_input():
    policy = tiny_policy("resnet18")
    tokens = 5.0 + 3.0 * torch.randn(64, *policy.config.token_shape)
    policy.set_token_statistics(tokens)
    standardised = policy._standardise(tokens)
    assert abs(float(standardised.mean())) < 0.05
    assert abs(float(standardised.std()) - 1.0) < 0.05
    assert {"token_mean", "token_std"} <= set(policy.state_dict())


def test_a_gsam2_head_also_reads_where_the_object_is():
    policy = tiny_policy("gsam2-head")
    assert policy.config.box_inputs and policy.decoder[0].in_features == policy.config.pooled_features
    current, goal, current_box, goal_box = example_inputs(policy)
    with torch.no_grad():
        left = policy(current, goal, torch.tensor([[0.0, 0.2, 0.2, 0.8, 1.0]]), goal_box)
        right = policy(current, goal, torch.tensor([[0.8, 0.2, 1.0, 0.8, 1.0]]), goal_box)
    assert not torch.allclose(left, right)  # same crop, other place: another action
    with pytest.raises(TypeError, match="object boxes"):
        policy(current, goal)
    assert not build_policy(PolicyConfig(encoder="resnet18", object_box=True)).config.box_inputs


@pytest.mark.parametrize("attention", ["uni", "bi"])
@pytest.mark.parametrize("pooling", ["panorama", "view"])
def test_the_goal_state_computed_once_gives_the_heads_logits(attention, pooling):
    policy = tiny_policy("resnet18", attention, pooling=pooling)
    shape = (3, *policy.config.token_shape)
    torch.manual_seed(1)
    current, goal = torch.randn(shape) * 2, torch.randn(shape) * 2
    policy.set_token_statistics(torch.cat([current, goal]))
    with torch.no_grad():
        state = policy.goal_state(goal)
        assert len(state) == (4 if attention == "bi" else 3)
        split = policy.head_from_goal_state(current, *state)
        whole = policy.head(current, goal)
    assert torch.allclose(split, whole, atol=1e-5), float((split - whole).abs().max())
    # another current frame with the same goal state: still the head's answer
    with torch.no_grad():
        other = torch.randn(shape)
        assert torch.allclose(policy.head_from_goal_state(other, *state), policy.head(other, goal), atol=1e-5)


def test_a_box_reading_gsam2_head_has_no_goal_state():
    policy = tiny_policy("gsam2-head")
    with pytest.raises(TypeError, match="object boxes"):
        policy.goal_state(torch.zeros(1, *policy.config.token_shape))
