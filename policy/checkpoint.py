"""Checkpoint files: ``{"format": "lastmeter.policy/1", "config": {...}, "state_dict": {...}}``.

Bare state_dicts, as research code saves them, load too when the architecture is given; a
``module.`` prefix left by ``DataParallel`` is stripped. Everything loads with
``weights_only=True``, so a checkpoint cannot run code.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import torch

from policy.config import PolicyConfig
from policy.model import NavigationPolicy, build_policy
from policy.resnet import describe_key_mismatch, load_strict
from configs.errors import UserError

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "lastmeter.policy/1"
#: Keys a checkpoint may lack (research code's state_dicts, older lastmeter files): their
#: defaults are the identity.
OPTIONAL_KEYS = ("token_mean", "token_std")
FROZEN_ENCODERS = ("dinov2-s",)


def save_checkpoint(model: NavigationPolicy, path: str | Path, include_frozen_encoder: bool = True) -> Path:
    """Save ``model`` with its config; ``include_frozen_encoder=False`` leaves out frozen DINOv2 weights."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = model.state_dict()
    if not include_frozen_encoder and model.config.encoder in FROZEN_ENCODERS:
        state = {k: v for k, v in state.items() if not k.startswith("encoder.")}
    torch.save({"format": CHECKPOINT_FORMAT, "config": model.config.to_dict(), "state_dict": state}, path)
    return path


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any] | None]:
    """Read a checkpoint file: (state_dict, config dict or None for a bare state_dict)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"checkpoint {path} does not exist: check the path")
    if not path.is_file():
        raise UserError(f"checkpoint {path} is not a file: pass the .pt file itself")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except PermissionError:
        raise UserError(f"checkpoint {path} is not readable: check its permissions") from None
    except Exception as exc:  # a corrupt or foreign file raises many different types
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(
            f"{path} is not a PyTorch checkpoint ({reason[:120]}): pass a file written by torch.save"
        ) from None
    if not isinstance(data, dict):
        raise UserError(f"{path} is not a checkpoint: it holds a {type(data).__name__}, not a dict")
    if "format" in data or "state_dict" in data:
        fmt = data.get("format")
        if fmt != CHECKPOINT_FORMAT:
            raise UserError(
                f"{path} has checkpoint format {fmt!r}, which this lastmeter cannot read: "
                f"it reads {CHECKPOINT_FORMAT} (re-save it with policy.save_checkpoint)"
            )
        state, config = data.get("state_dict"), data.get("config")
        if not isinstance(state, dict) or not isinstance(config, dict):
            raise UserError(f"{path} is a {CHECKPOINT_FORMAT} file without a state_dict or config: it is damaged")
        return state, config
    if not data or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in data.items()):
        raise UserError(f"{path} is not a checkpoint: a dict without 'format' must be a state_dict of tensors")
    return data, None


def load_checkpoint(
    path: str | Path,
    config: PolicyConfig | None = None,
    resnet_weights: str | Path | None = None,
    dinov2_dir: str | Path | None = None,
    image_size: tuple[int, int] | None = None,
) -> tuple[NavigationPolicy, PolicyConfig]:
    """Load a policy in eval mode from a checkpoint.

    Args:
        path: a ``lastmeter.policy/1`` file or a bare state_dict.
        config: the architecture of a bare state_dict; for a full checkpoint, fields given here
            must agree with the saved config.
        resnet_weights, dinov2_dir: the frozen encoder's weights, for a checkpoint that omits them.
        image_size: run the policy at another input size (the weights do not depend on it:
            the encoders are convolutional or patch-based and the head pools globally).
    """
    state, saved_config = read_checkpoint(path)
    state = {k.removeprefix("module."): v for k, v in state.items()}
    if saved_config is not None:
        checkpoint_config = PolicyConfig.from_dict(saved_config)
        if config is not None:
            _check_agrees(checkpoint_config, config, path)
        config = checkpoint_config
    elif config is None:
        config = PolicyConfig()
        log.warning("%s is a bare state_dict: assuming the default architecture %s", path, config)
    if image_size is not None and tuple(image_size) != config.image_size:
        config = dataclasses.replace(config, image_size=tuple(image_size))

    model = build_policy(config, resnet_weights=resnet_weights, dinov2_dir=dinov2_dir)
    expected = model.state_dict()
    has_encoder = any(k.startswith("encoder.") for k in state)
    external_encoder = resnet_weights is not None or dinov2_dir is not None
    if model.encoder is not None and not has_encoder:
        if not external_encoder:
            flag = "--resnet-weights PATH" if config.encoder == "resnet18" else "--dinov2-dir PATH"
            raise UserError(f"{path} does not carry the {config.encoder} encoder weights: pass {flag}")
        state = {**{k: v for k, v in expected.items() if k.startswith("encoder.")}, **state}
    state = {**{k: expected[k] for k in OPTIONAL_KEYS if k in expected and k not in state}, **state}
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        raise UserError(
            f"{path} does not match the {config.encoder}-{config.attention} architecture: "
            f"{describe_key_mismatch(missing, unexpected)}"
        )
    load_strict(model, state, str(path))
    return model.eval(), config


def _check_agrees(saved: PolicyConfig, given: PolicyConfig, path: str | Path) -> None:
    default = PolicyConfig()
    for field in dataclasses.fields(PolicyConfig):
        if field.name == "image_size":
            continue  # may change: see load_checkpoint's image_size
        value = getattr(given, field.name)
        if value != getattr(default, field.name) and value != getattr(saved, field.name):
            raise UserError(
                f"{path} was saved with {field.name}={getattr(saved, field.name)!r} but {value!r} was given: "
                "drop the option, the checkpoint carries its architecture"
            )
