"""OWLv2 detection on onnxruntime: the text tower once per prompt, the image tower once per frame.

``detector_text.onnx`` embeds the tokenized prompt at ``set_prompt``; ``detector_image.onnx``
scores every image patch's box against that embedding each step. The prompt is tokenized with
the ``tokenizers`` package from the ``tokenizer.json`` copied into the bundle at export time,
padded with the model's pad id the way OWLv2's processor pads (to the text tower's length).
Views are letterboxed to OWLv2's square input (top-left, grey padding, as its image processor
pads before resizing), so boxes come back relative to the square and map to view pixels by the
view's longest side.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from runtime.grounded.detector import pad_ids, pixel_box, sigmoid
from configs.errors import UserError
from runtime.grounded.features import Detection

TOKENIZER_FILE = "detector_tokenizer.json"
#: OWLv2's processor pads to a square with 0.5 grey before resizing.
PAD_VALUE = 128


def load_json_tokenizer(path: Path):
    """A ``tokenizers`` tokenizer from its ``tokenizer.json``, with its own padding and truncation off."""
    from tokenizers import Tokenizer

    if not Path(path).is_file():
        raise UserError(f"{path} is missing: re-export the bundle")
    tokenizer = Tokenizer.from_file(str(path))
    tokenizer.no_padding()
    tokenizer.no_truncation()
    return tokenizer


def tokenize_query(tokenizer, prompt: str, length: int, pad_id: int) -> tuple[np.ndarray, np.ndarray]:
    """"green chair" -> (1, length) ids "<start> green chair <end>" padded with ``pad_id``, and the mask."""
    text = prompt.strip()
    if not text:
        raise UserError("the prompt is empty: name the target object, e.g. --prompt 'green chair'")
    padded, mask = pad_ids(tokenizer.encode(text).ids, prompt, length, pad_id)
    return padded[None], mask[None]


def letterbox(view: np.ndarray, side: int) -> np.ndarray:
    """uint8 (H, W, 3) -> (side, side, 3): scaled so its longest side is ``side``, top-left, grey elsewhere."""
    height, width = view.shape[:2]
    scale = side / max(height, width)
    new_w, new_h = max(1, round(width * scale)), max(1, round(height * scale))
    canvas = np.full((side, side, 3), PAD_VALUE, np.uint8)
    canvas[:new_h, :new_w] = cv2.resize(view, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    return canvas


def select_patches(logits: np.ndarray, boxes: np.ndarray, view: str, image_hw: tuple[int, int],
                   threshold: float) -> list[Detection]:
    """One view's (P, Q) logits and (P, 4) boxes relative to its letterbox -> detections in its pixels."""
    scores = sigmoid(logits).max(-1)
    side = max(image_hw)  # the letterbox is square, the view at its top left
    return [Detection(pixel_box(boxes[p], (side, side), image_hw), float(scores[p]), view)
            for p in np.flatnonzero(scores > threshold)]


class Owlv2Detector:
    """Boxes of the prompt's object in each view; the prompt is embedded once, at ``set_prompt``."""

    def __init__(self, text: ort.InferenceSession, image: ort.InferenceSession, tokenizer, text_length: int,
                 pad_id: int, threshold: float = 0.1) -> None:
        self.text, self.image, self.tokenizer = text, image, tokenizer
        self.text_length, self.pad_id, self.threshold = text_length, pad_id, threshold
        self.side = int(image.get_inputs()[0].shape[1])
        self.query: np.ndarray | None = None

    def set_prompt(self, prompt: str) -> None:
        ids, mask = tokenize_query(self.tokenizer, prompt, self.text_length, self.pad_id)
        self.query = self.text.run(["text_embeds"], {"input_ids": ids, "attention_mask": mask})[0]

    def detect(self, views: Sequence[np.ndarray], names: Sequence[str]) -> list[list[Detection]]:
        """uint8 RGB views (H, W, 3) -> each view's detections, boxes in that view's pixels."""
        if self.query is None:
            raise RuntimeError("set_prompt() must be called before detect()")
        batch = np.stack([letterbox(v, self.side) for v in views])
        query = np.repeat(self.query[None], len(views), 0)
        logits, boxes = self.image.run(["logits", "boxes"], {"views": batch, "query_embeds": query})
        return [select_patches(logits[i], boxes[i], names[i], views[i].shape[:2], self.threshold)
                for i in range(len(views))]
