"""Loading transformers models from local directories only: no download can happen at run time."""

from __future__ import annotations

from pathlib import Path

from runtime.errors import UserError


def from_local_dir(model_class, directory: str | Path, what: str, release: str):
    """``model_class.from_pretrained(directory)`` offline, with one-line errors naming ``release``."""
    directory = Path(directory)
    if not (directory / "config.json").is_file():
        raise UserError(f"{directory} is not a Hugging Face model directory (no config.json): "
                        f"pass the local folder of {release} (saved with save_pretrained)")
    try:
        return model_class.from_pretrained(str(directory), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot load {what} from {directory}: {str(exc).splitlines()[0][:150]}") from None
