"""Text-prompted detection on onnxruntime: the prompt tokenized without torch, boxes thresholded.

Grounding DINO scores every query box against every prompt token. As the thesis does, a box is
kept when its best prompt-token score exceeds ``box_threshold`` (0.4) and some word token of the
prompt exceeds ``text_threshold`` (0.45). Masked text positions come out of the graph as -inf,
which the sigmoid turns into 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from configs.errors import UserError
from runtime.grounded.features import Detection

VOCAB_FILE = "detector_vocab.txt"
#: Grounding DINO's phrase delimiters in the BERT vocabulary: [CLS], [SEP], ".", "?".
SPECIAL_TOKEN_IDS = (101, 102, 1012, 1029)


def load_tokenizer(vocab: Path):
    """BERT's uncased WordPiece tokenizer from a ``vocab.txt`` (the ``tokenizers`` package, no torch)."""
    from tokenizers import BertWordPieceTokenizer

    if not Path(vocab).is_file():
        raise UserError(f"{vocab} is missing: re-export the bundle")
    return BertWordPieceTokenizer(str(vocab), lowercase=True)


def tokenize_prompt(tokenizer, prompt: str, length: int) -> tuple[np.ndarray, np.ndarray]:
    """"green chair" -> ids of "[CLS] green chair . [SEP]" padded to ``length``, and the attention mask.

    Grounding DINO expects lower-case phrases ending in a full stop, as its processor writes them.
    """
    text = prompt.strip().lower()
    if not text:
        raise UserError("the prompt is empty: name the target object, e.g. --prompt 'green chair'")
    if not text.endswith("."):
        text += " ."
    return pad_ids(tokenizer.encode(text).ids, prompt, length)


def pad_ids(ids: Sequence[int], prompt: str, length: int, pad_id: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A prompt's token ids padded to ``length`` with ``pad_id``, and the attention mask; too long is refused."""
    if len(ids) > length:
        raise UserError(f"the prompt '{prompt}' is {len(ids)} tokens long, the detector takes {length}: shorten it")
    padded = np.full(length, pad_id, np.int64)
    padded[: len(ids)] = ids
    mask = np.zeros(length, np.int64)
    mask[: len(ids)] = 1
    return padded, mask


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def pixel_box(box: np.ndarray, scale: tuple[float, float], image_hw: tuple[int, int]) -> tuple[float, ...]:
    """A relative cx-cy-w-h box scaled by (x, y) -> x0-y0-x1-y1 pixels, clipped to the image."""
    cx, cy, w, h = box[0] * scale[0], box[1] * scale[1], box[2] * scale[0], box[3] * scale[1]
    height, width = image_hw
    return tuple(float(v) for v in np.clip([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 0, [width, height] * 2))


def select_boxes(logits: np.ndarray, boxes: np.ndarray, input_ids: np.ndarray, view: str, image_hw: tuple[int, int],
                 box_threshold: float, text_threshold: float) -> list[Detection]:
    """One view's (Q, T) logits and (Q, 4) relative cx-cy-w-h boxes -> detections in its pixels."""
    words = np.zeros(logits.shape[-1], bool)
    length = min(len(input_ids), logits.shape[-1])
    words[:length] = (input_ids[:length] != 0) & ~np.isin(input_ids[:length], SPECIAL_TOKEN_IDS)
    scores = sigmoid(logits)
    best = scores.max(-1)
    keep = (best > box_threshold) & (scores[:, words] > text_threshold).any(-1) if words.any() else np.zeros(len(best), bool)
    height, width = image_hw
    return [Detection(pixel_box(boxes[q], (width, height), image_hw), float(best[q]), view) for q in np.flatnonzero(keep)]


class GroundingDinoDetector:
    """Boxes of the prompt's object in each view; the prompt is tokenized once, at ``set_prompt``."""

    def __init__(self, session: ort.InferenceSession, tokenizer, text_length: int,
                 box_threshold: float = 0.4, text_threshold: float = 0.45) -> None:
        self.session, self.tokenizer, self.text_length = session, tokenizer, text_length
        self.box_threshold, self.text_threshold = box_threshold, text_threshold
        shape = session.get_inputs()[0].shape
        self.input_hw = (int(shape[1]), int(shape[2]))
        self.ids: np.ndarray | None = None
        self.mask: np.ndarray | None = None

    def set_prompt(self, prompt: str) -> None:
        self.ids, self.mask = tokenize_prompt(self.tokenizer, prompt, self.text_length)

    def detect(self, views: Sequence[np.ndarray], names: Sequence[str]) -> list[list[Detection]]:
        """uint8 RGB views (H, W, 3) -> each view's detections, boxes in that view's pixels."""
        if self.ids is None:
            raise RuntimeError("set_prompt() must be called before detect()")
        height, width = self.input_hw
        batch = np.stack([cv2.resize(v, (width, height), interpolation=cv2.INTER_LINEAR) for v in views])
        count = len(views)
        logits, boxes = self.session.run(["logits", "boxes"], {
            "views": batch, "input_ids": np.repeat(self.ids[None], count, 0),
            "attention_mask": np.repeat(self.mask[None], count, 0)})
        return [select_boxes(logits[i], boxes[i], self.ids, names[i], views[i].shape[:2],
                             self.box_threshold, self.text_threshold) for i in range(count)]
