"""One way to open any bundle: its manifest says its kind, and the kind says which runner steps it.

``open_policy`` is what lm-run, lm-eval, the soak and the benchmarks load a bundle with; each runner
it returns satisfies ``runtime.step_policy.StepPolicy``.
"""

from __future__ import annotations

from pathlib import Path

from runtime.manifest import Manifest, verify_bundle
from runtime.step_policy import StepPolicy

#: The kinds of bundle, as ``bundle_kind`` names them.
KINDS = ("geometry", "grounded", "image")


def bundle_kind(manifest: Manifest) -> str:
    """geometry (the object-centric head on mask features), grounded (Grounded SAM2 or OWLv2 with
    SAM2 and a head) or image (an image encoder, ResNet18 or DINOv2, and a head)."""
    if manifest.encoder == "geometry":
        return "geometry"
    if manifest.raw.get("grounding"):
        return "grounded"
    return "image"


def open_policy(bundle: str | Path, config) -> StepPolicy:
    """Verify ``bundle`` and open it with the runner of its kind; ``config`` is the runtime's settings
    (``RuntimeConfig``: its inference, grounding and tracking sections)."""
    bundle = Path(bundle)
    manifest = verify_bundle(bundle)
    kind = bundle_kind(manifest)
    if kind == "geometry":
        from runtime.geometry_policy import GeometryPolicy

        return GeometryPolicy.load(bundle, config.inference, config.grounding, config.tracking, config.alignment)
    if kind == "grounded":
        from runtime.grounded.policy import GroundedPolicy

        return GroundedPolicy.load(bundle, config.inference, config.grounding)
    from runtime.policy import Policy

    return Policy.load(bundle, config.inference)
