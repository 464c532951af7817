"""``lm-export --teacher``: a teacher bundle, Grounded SAM2's detector and SAM2 without a head.

lm-label's teacher needs no policy (runtime/grounded/teacher.py), so nothing should make a lab
train or invent a head checkpoint to label its recordings. The graphs are exported and checked
against PyTorch exactly as in a Grounded SAM2 policy bundle (``export.bundle``'s stages), each
distinct weight is stored once, and the manifest's format (``lastmeter.teacher/1``) keeps it out
of every policy loader.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from export.bundle import check_output_dir, export_detector_graphs, export_sam2_graphs
from export.manifest import publish, stamp_props, staging_dir, stored_graphs, versions
from export.progress import Progress
from export.settings import ExportConfig
from runtime.manifest import TEACHER_FORMAT


def export_teacher_bundle(out_dir: str | Path, sam2: Any, detector: Any, detector_kind: str,
                          settings: ExportConfig | None = None, detector_vocab: Path | None = None,
                          detector_dir: Path | None = None, source: dict[str, Any] | None = None,
                          progress: Progress | None = None) -> dict[str, Any]:
    """Export ``sam2`` (a transformers ``Sam2Model``) and ``detector`` (of ``detector_kind``,
    ``grounding-dino`` or ``owlv2``) into ``out_dir``; return the manifest. ``UserError`` on any
    failed check, and nothing is written then."""
    settings = settings or ExportConfig()
    progress = progress or Progress(quiet=True)
    out_dir = Path(out_dir)
    check_output_dir(out_dir)
    with staging_dir(out_dir) as staging:
        graphs, grounding = export_sam2_graphs(sam2, staging, settings, progress)
        detector_graphs, entries = export_detector_graphs(detector, detector_kind, staging, settings, progress,
                                                          detector_vocab, detector_dir)
        graphs.update(detector_graphs)
        for role, path in graphs.items():
            stamp_props(path, {"lastmeter.format": TEACHER_FORMAT, "lastmeter.role": role,
                               "lastmeter.detector": detector_kind})
        with progress.step(f"writing {out_dir}"):
            weights, specs = stored_graphs(graphs)
            manifest = {
                "format": TEACHER_FORMAT,
                "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
                "grounding": {**grounding, **entries},
                "opset": settings.opset,
                "graphs": specs,
                "weights": weights.to_dict(),
                "versions": versions(),
                "source": source or {},
                "precision": "fp32",
            }
            publish(staging, out_dir, manifest)
    return manifest
