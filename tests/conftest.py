"""Shared fixtures: tiny, seeded policies so the suite stays fast on two cores."""

from __future__ import annotations

import pytest

# Small sizes that still exercise every code path: ResNet18 at 64x64 gives a 2x2 map per view,
# DINOv2 with two blocks at 28x42 gives 2x3 patches, gsam2-head pools to a 4x4 grid.
TINY = {
    "resnet18": {"image_size": (64, 64)},
    "dinov2-s": {"image_size": (28, 42), "dinov2_layers": 2},
    "gsam2-head": {"gsam2_grid": (4, 4)},
}


def tiny_config(encoder: str, attention: str = "uni", **extra):
    from policy import PolicyConfig

    return PolicyConfig(encoder=encoder, attention=attention, **{**TINY[encoder], **extra})


def tiny_policy(encoder: str, attention: str = "uni", seed: int = 0, **extra):
    import torch

    from policy import build_policy

    torch.manual_seed(seed)
    return build_policy(tiny_config(encoder, attention, **extra)).eval()


def example_inputs(policy, batch: int = 1, seed: int = 0):
    """Random (current, goal) inputs shaped for ``policy.forward``."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    config = policy.config
    if config.encoder == "gsam2-head":
        shape = (batch, *config.token_shape)
    else:
        shape = (batch, len(config.views), 3, *config.image_size)
    return torch.rand(shape, generator=generator), torch.rand(shape, generator=generator)


@pytest.fixture
def tiny():
    return tiny_policy


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    """A ResNet18-uni bundle at 64x64 with seeded random weights, exported once per session."""
    from export.bundle import export_bundle

    out = tmp_path_factory.mktemp("bundle") / "tiny-resnet18-uni"
    export_bundle(tiny_policy("resnet18", "uni", seed=2), out)
    return out


def tiny_sam2_config(side: int = 128):
    """A SAM2 a few MB large with the released model's structure: Hiera stages, FPN, 256-d embeddings."""
    from transformers import Sam2Config
    from transformers.models.sam2.configuration_sam2 import Sam2HieraDetConfig, Sam2VisionConfig

    backbone = Sam2HieraDetConfig(
        hidden_size=16, num_attention_heads=1, image_size=[side, side], blocks_per_stage=[1, 1, 2, 1],
        embed_dim_per_stage=[16, 32, 64, 128], num_attention_heads_per_stage=[1, 1, 2, 2],
        window_size_per_stage=[4, 4, 4, 4], global_attention_blocks=[3],
        window_positional_embedding_background_size=[4, 4],
    )
    vision = Sam2VisionConfig(
        backbone_config=backbone.to_dict(), backbone_channel_list=[128, 64, 32, 16], fpn_hidden_size=256,
        backbone_feature_sizes=[[side // 4] * 2, [side // 8] * 2, [side // 16] * 2],
    )
    return Sam2Config(vision_config=vision.to_dict(), prompt_encoder_config={"image_size": side, "patch_size": 16})


#: Words of the tiny test vocabulary, placed after BERT's special ids.
TINY_WORDS = ("green", "blue", "chair", "a", "table", "red")


def write_tiny_bert_vocab(path):
    """A WordPiece vocab.txt with BERT's ids for [PAD] 0, [UNK] 100, [CLS] 101, [SEP] 102, '.' 1012, '?' 1029."""
    tokens = [f"[unused{i}]" for i in range(1100)]
    tokens[0], tokens[100], tokens[101], tokens[102], tokens[103] = "[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"
    tokens[1012], tokens[1029] = ".", "?"
    for offset, word in enumerate(TINY_WORDS):
        tokens[1040 + offset] = word
    path.write_text("\n".join(tokens) + "\n")
    return path


def tiny_grounding_dino_config(side: int = 128):
    """Grounding DINO with the released structure (Swin, BERT, deformable encoder/decoder), under 1 M parameters."""
    from transformers import BertConfig, GroundingDinoConfig, SwinConfig

    swin = SwinConfig(embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 2, 2], window_size=4, image_size=side,
                      out_features=["stage2", "stage3", "stage4"])
    bert = BertConfig(vocab_size=1100, hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=64, max_position_embeddings=64)
    return GroundingDinoConfig(
        backbone_config=swin.to_dict(), text_config=bert.to_dict(), d_model=32, encoder_layers=1, decoder_layers=2,
        encoder_ffn_dim=64, decoder_ffn_dim=64, encoder_attention_heads=2, decoder_attention_heads=2, num_queries=20,
        max_text_len=16, num_feature_levels=4, encoder_n_points=2, decoder_n_points=2, use_pretrained_backbone=False,
        use_timm_backbone=False,
    )


@pytest.fixture(scope="session")
def tiny_gsam2_bundle(tmp_path_factory):
    """A complete Grounded SAM2 bundle: tiny random Grounding DINO (96x128), SAM2 (128) and head."""
    import torch

    from export.cli import main as export_main
    from policy import save_checkpoint
    from policy.grounding_dino import load_grounding_dino
    from policy.sam2 import load_sam2

    root = tmp_path_factory.mktemp("gsam2")
    torch.manual_seed(0)
    load_sam2(config=tiny_sam2_config()).save_pretrained(root / "sam2")
    load_grounding_dino(config=tiny_grounding_dino_config()).save_pretrained(root / "gdino")
    write_tiny_bert_vocab(root / "gdino" / "vocab.txt")
    checkpoint = save_checkpoint(tiny_policy("gsam2-head"), root / "head.pt")
    code = export_main([str(checkpoint), "-o", str(root / "bundle"), "--sam2-dir", str(root / "sam2"),
                        "--detector-dir", str(root / "gdino"), "--set", "grounding.detector_size=[96,128]",
                        "--set", "grounding.text_length=12", "-q"])
    assert code == 0
    return root / "bundle"
