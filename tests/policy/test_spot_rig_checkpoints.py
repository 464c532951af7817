"""The Spot-rig checkpoints that docs/results/2026-12-23-spot-bundle.md evaluated: kept so that its
bundle can be exported again (`lm-export HEAD --segmenter SEG`) without 47 minutes of recipes."""

import json
from pathlib import Path

from policy import load_checkpoint
from policy.segmenter import load_segmenter
from runtime.manifest import sha256_file

DATA = Path(__file__).resolve().parents[1] / "data"
PAGE = Path(__file__).resolve().parents[2] / "docs" / "results" / "2026-12-23-spot-bundle.md"


def test_the_head_and_segmenter_are_the_ones_the_results_page_names_and_learnt_spots_rig():
    page = PAGE.read_text()
    for name in ("spot-rig-head.pt", "spot-rig-segmenter.pt"):
        assert sha256_file(DATA / name) in page, f"{name} is not the checkpoint the page evaluated"
    _, config = load_checkpoint(DATA / "spot-rig-head.pt")
    assert config.geometry.rig == "spot" and (config.hidden_dim, config.decoder_layers) == (512, 4)
    segmenter = load_segmenter(DATA / "spot-rig-segmenter.pt")
    record = json.loads((DATA / "spot-rig-segmenter.json").read_text())
    assert record["settings"]["rig"] == "spot" and segmenter.training_info["selected_epoch"] == record["selected_epoch"]
