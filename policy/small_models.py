"""Small random-weight configurations of SAM2, Grounding DINO and OWLv2, with their tokenizer files.

They keep the released models' structure (Hiera stages and FPN; Swin + BERT with deformable
attention; CLIP towers with per-patch boxes) at a size a CPU runs in milliseconds, for the tests
and for running the Grounded SAM2 pipeline end to end where the released weights are not on disk
(``python -m bench.random_grounding_models``). Random detectors find nothing meaningful.
"""

from __future__ import annotations

import json
from pathlib import Path

#: Words the small vocabularies know whole, after their special tokens.
WORDS = ("green", "blue", "chair", "a", "table", "red")
CLIP_WORDS = WORDS + ("photo", "of")


def sam2_config(side: int):
    from transformers import Sam2Config
    from transformers.models.sam2.configuration_sam2 import Sam2HieraDetConfig, Sam2VisionConfig

    backbone = Sam2HieraDetConfig(
        hidden_size=16, num_attention_heads=1, image_size=[side, side], blocks_per_stage=[1, 1, 2, 1],
        embed_dim_per_stage=[16, 32, 64, 128], num_attention_heads_per_stage=[1, 1, 2, 2],
        window_size_per_stage=[4, 4, 4, 4], global_attention_blocks=[3], window_positional_embedding_background_size=[4, 4])
    vision = Sam2VisionConfig(backbone_config=backbone.to_dict(), backbone_channel_list=[128, 64, 32, 16],
                              fpn_hidden_size=256, backbone_feature_sizes=[[side // 4] * 2, [side // 8] * 2, [side // 16] * 2])
    return Sam2Config(vision_config=vision.to_dict(), prompt_encoder_config={"image_size": side, "patch_size": 16})


def write_bert_vocab(path: Path) -> Path:
    """BERT's special ids ([PAD] 0, [UNK] 100, [CLS] 101, [SEP] 102, '.' 1012) and a few object words."""
    tokens = [f"[unused{i}]" for i in range(1100)]
    tokens[0], tokens[100], tokens[101], tokens[102], tokens[103] = "[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"
    tokens[1012], tokens[1029] = ".", "?"
    for offset, word in enumerate(WORDS):
        tokens[1040 + offset] = word
    path.write_text("\n".join(tokens) + "\n")
    return path


def grounding_dino_config(side: int = 128):
    from transformers import BertConfig, GroundingDinoConfig, SwinConfig

    # One Swin feature map and one level made from it by the input projection's extra convolution:
    # still multi-scale deformable attention, at 1,160 graph nodes instead of 1,480 (the ONNX optimiser's
    # rewrite passes grow with the node count, and they are most of the export's time).
    swin = SwinConfig(embed_dim=16, depths=[1, 1, 1], num_heads=[1, 1, 2], window_size=4, image_size=side,
                      out_features=["stage3"])
    bert = BertConfig(vocab_size=1100, hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                      max_position_embeddings=64)
    return GroundingDinoConfig(
        backbone_config=swin.to_dict(), text_config=bert.to_dict(), d_model=32, encoder_layers=1, decoder_layers=2,
        encoder_ffn_dim=64, decoder_ffn_dim=64, encoder_attention_heads=2, decoder_attention_heads=2, num_queries=20,
        max_text_len=16, num_feature_levels=2, encoder_n_points=2, decoder_n_points=2, use_pretrained_backbone=False,
        use_timm_backbone=False)


def write_clip_tokenizer(directory: Path) -> int:
    """A byte-level CLIP BPE vocabulary with a few whole words; end-of-text is the highest id."""
    from transformers import CLIPTokenizer
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    symbols = list(bytes_to_unicode().values())
    vocab, merges = symbols + [s + "</w>" for s in symbols], []
    for word in CLIP_WORDS:
        parts = list(word[:-1]) + [word[-1] + "</w>"]
        while len(parts) > 1:
            merges.append(f"{parts[0]} {parts[1]}")
            parts = [parts[0] + parts[1]] + parts[2:]
            if parts[0] not in vocab:
                vocab.append(parts[0])
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "vocab.json").write_text(json.dumps({t: i for i, t in enumerate(vocab)}))
    (directory / "merges.txt").write_text("#version: 0.2\n" + "\n".join(dict.fromkeys(merges)) + "\n")
    CLIPTokenizer(str(directory / "vocab.json"), str(directory / "merges.txt"), pad_token="!").save_pretrained(directory)
    return len(vocab)


def owlv2_config(vocab_size: int, side: int = 64):
    from transformers import Owlv2Config

    text = dict(vocab_size=vocab_size, hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                max_position_embeddings=16, bos_token_id=vocab_size - 2, eos_token_id=vocab_size - 1, pad_token_id=0)
    vision = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=side,
                  patch_size=16)
    return Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)
