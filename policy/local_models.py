"""Loading transformers models from local directories only: no download can happen at run time."""

from __future__ import annotations

import json
from pathlib import Path

from configs.errors import UserError


def from_local_dir(model_class, directory: str | Path, what: str, release: str, hint: str = ""):
    """``model_class.from_pretrained(directory)`` offline, with one-line errors naming ``release``.

    A directory of another model type is refused before loading: transformers would only warn
    and build the wrong model with random weights.
    """
    directory = Path(directory)
    if not (directory / "config.json").is_file():
        raise UserError(f"{directory} is not a Hugging Face model directory (no config.json): "
                        f"pass the local folder of {release} (saved with save_pretrained)")
    try:
        found = json.loads((directory / "config.json").read_text()).get("model_type")
    except (OSError, ValueError):
        found = None
    expected = getattr(getattr(model_class, "config_class", None), "model_type", None)
    if found and expected and found != expected:
        raise UserError(f"{directory} holds a {found} model, not {what} ({expected}): pass the local folder of {release}{hint}")
    try:
        return model_class.from_pretrained(str(directory), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot load {what} from {directory}: {str(exc).splitlines()[0][:150]}") from None
