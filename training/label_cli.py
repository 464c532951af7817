"""``lm-label``: a teacher's masks of the robot's own recordings, for distilling the segmenter.

    lm-label RECORDINGS... --teacher BUNDLE --prompt chair -o labels/     # Grounded SAM2 bundle
    lm-label data/random --teacher stand-in --mask-noise --prompt chair -o labels/   # simulator stand-in
    lm-label ... --ray            # one Ray task per frame (RAY_ADDRESS, or a local instance)

Samples every ``label.stride``-th step (near-duplicates dropped), writes one file per frame
(a stopped run resumes), filters labels it should not trust and says how many it kept
(``training/labels.py``; settings: ``label:`` in configs/train.yaml, ``ray:`` and
``mask_noise:`` in configs/sim.yaml). Then
``lm-train --recipe segmenter --init SEG.pt --labels DIR`` distils the segmenter from them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from configs import default_config_path
from configs.errors import UserError, add_debug_flag, run_reporting_errors
from configs.loader import check_output_dir, int_in, load_config
from training.labels import TeacherSpec, check_teacher, label_recordings, recording_files, recording_info
from training.settings import TrainConfig


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-label", description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", help=".mcap recordings (lm-run --record, lm-collect) or directories of them")
    parser.add_argument("--teacher", required=True, metavar="BUNDLE|stand-in",
                        help="a teacher bundle directory (lm-export --teacher --sam2-dir DIR --detector-dir DIR "
                             "-o TEACHER) or a Grounded SAM2 policy bundle, or "
                             "stand-in: the simulator's masks at the recorded pose (lm-collect recordings only)")
    parser.add_argument("--prompt", required=True, help="the category to mask, as the teacher is prompted ('chair')")
    parser.add_argument("-o", "--out", required=True, help="directory for the frame files and labels.json")
    parser.add_argument("--mask-noise", action="store_true",
                        help="--teacher stand-in: give its masks the noise of mask_noise: in configs/sim.yaml")
    parser.add_argument("--stride", type=int_in(1, 100_000), help="label every N-th step (label.stride, default 5)")
    parser.add_argument("--workers", type=int_in(1, 256), help="processes labelling at once (label.workers, default 1)")
    parser.add_argument("--ray", action="store_true",
                        help="one Ray task per frame, on the cluster RAY_ADDRESS names or a local instance "
                             "(pip install .[scale]; resources: ray: in configs/sim.yaml)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    parser.add_argument("--config", metavar="FILE", help="a YAML file over configs/train.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting: label.* of configs/train.yaml, ray.* and mask_noise.* of "
                             "configs/sim.yaml (--set label.min_score=0.5)")
    add_debug_flag(parser)
    return parser


#: ``--set`` keys of configs/sim.yaml (the rest are configs/train.yaml's ``label:``).
SIM_SECTIONS = ("ray.", "mask_noise.")


def teacher_spec(args, sim) -> TeacherSpec:
    if args.teacher == "stand-in":
        noise = None
        if args.mask_noise:
            noise = dataclasses.asdict(dataclasses.replace(sim.mask_noise, enabled=True))
        return TeacherSpec("stand-in", args.prompt, mask_noise=noise)
    if args.mask_noise:
        raise UserError("--mask-noise is the stand-in teacher's: drop it, or use --teacher stand-in")
    if not Path(args.teacher).is_dir():
        raise UserError(f"--teacher {args.teacher} is neither a teacher bundle directory nor stand-in: export one with "
                        "lm-export --teacher --sam2-dir DIR --detector-dir DIR -o TEACHER")
    return TeacherSpec("grounded", args.prompt, bundle=str(Path(args.teacher)))


def check_recordings(files: list[Path], spec: TeacherSpec) -> None:
    """Every recording readable and with camera views (and, for the stand-in, a world) before any work."""
    from runtime.recording import read_episode

    for path in files:
        recording_info(path, spec)
        topics = read_episode(path, decode_images=False).topics
        if not any(t.startswith("/cam/") and not t.endswith("_target") for t in topics):
            raise UserError(f"{path} has no camera streams (/cam/<view>): record it with lm-run --record or lm-collect")


def progress_line(quiet: bool):
    def show(done: int, total: int, elapsed: float) -> None:
        if quiet:
            return
        eta = elapsed / done * (total - done)
        sys.stderr.write(f"\r[{done}/{total}] frames labelled, {elapsed:.0f} s, about {eta:.0f} s left  ")
        sys.stderr.flush()
    return show


def run(args) -> int:
    from sim.settings import load_sim_config

    sim_overrides = [o for o in args.overrides if o.startswith(SIM_SECTIONS)]
    overrides = [o for o in args.overrides if not o.startswith(SIM_SECTIONS)] + [
        f"label.{k}={getattr(args, k)}" for k in ("stride", "workers") if getattr(args, k) is not None]
    config = load_config(TrainConfig, default_config_path("train"), args.config, overrides)
    sim = load_sim_config(None, sim_overrides)
    spec = teacher_spec(args, sim)
    out = check_output_dir(args.out, "-o")
    check_teacher(spec)
    files = recording_files(args.recordings)
    check_recordings(files, spec)
    if args.ray:
        from sim.ray_engine import init_ray

        init_ray()
    out.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    result = label_recordings(files, spec, out, config.label, sim.ray if args.ray else None,
                              progress_line(args.quiet))
    if not args.quiet and result.labelled:
        sys.stderr.write("\n")
    counts = result.index["counts"]
    print(f"labelled {result.labelled} frames ({result.resumed} from before) of {len(files)} recordings with "
          f"{result.index['teacher']['name']} in {time.monotonic() - began:.0f} s: kept {counts['kept']} of "
          f"{counts['views']} views ({counts['kept_with_target']} with a {args.prompt}), refused {counts['low score']} "
          f"for a low score and {counts['jump']} that jumped -> {out / 'labels.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-label", lambda: run(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
