"""``lm-train``: behaviour cloning on recorded episodes (MCAP from ``lm-collect`` / ``lm-run --record``).

    lm-train DATA... -o OUT.pt [--encoder resnet18] [--image-size 224x224] [--epochs 30] ...
    lm-train --recipe object-centric -o OUT.pt      # the object-geometry policy from scratch
    lm-train --recipe segmenter -o SEG.pt           # its category segmenter, from renders
    lm-train --recipe segmenter --init SEG.pt -o SEG2.pt   # trained on further renders from SEG.pt
    lm-train --recipe segmenter --init SEG.pt DATA... -o SEG2.pt   # fine-tuned on recorded masks
    lm-train --recipe segmenter --init SEG.pt --labels DIR -o SEG2.pt   # distilled from lm-label's teacher

The command line of ``policy.train``. It sits above the policy package because it also reaches
lm-export's int8 encoder: ``--int8-noise`` measures that encoder's token errors
(``training.int8_noise``) and hands them to the training loop. Settings: configs/train.yaml.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from configs import default_config_path
from configs.errors import UserError, add_debug_flag, run_reporting_errors
from configs.loader import check_output_file, load_config, parse_image_size
from export.settings import CALIBRATION_METHODS, STATIC_ENCODERS
from training.recipe import RECIPES
from runtime.geometry import RIGS
from training.settings import TrainConfig

#: Flags that override a key of configs/train.yaml, and that key.
TRAIN_FLAGS = {"epochs": "epochs", "batch_size": "batch_size", "lr": "lr", "holdout": "holdout", "stride": "stride",
               "seed": "seed", "token_noise": "token_noise", "int8_noise": "int8_noise"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lm-train", description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="*", help="directories of .mcap episodes (or files)")
    parser.add_argument("--recipe", choices=RECIPES,
                        help="object-centric: collect in randomised worlds, train the geometry head, DAgger, select "
                             "on held-out worlds (recipe: in configs/train.yaml); takes no DATA. segmenter: render "
                             "randomised worlds, train the category segmenter (segmenter: in configs/train.yaml)")
    parser.add_argument("--init", metavar="SEG.pt",
                        help="--recipe segmenter: start from this segmenter (scored as epoch 0, kept if no epoch "
                             "beats it) and train it further on renders, or on DATA (recorded episodes with target "
                             "masks) instead")
    parser.add_argument("--labels", metavar="DIR",
                        help="--recipe segmenter: distil from a teacher's labels (lm-label -o DIR), mixed with renders "
                             "(segmenter.label_render_worlds), selecting on held-out recordings")
    parser.add_argument("--rig", choices=RIGS,
                        help="--recipe: the cameras it learns from (recipe.rig, segmenter.rig; default mock): spot = "
                             "Spot's body cameras, made into views as the driver makes them (greyscale for the segmenter)")
    parser.add_argument("-o", "--output", default="checkpoints/policy.pt")
    parser.add_argument("--encoder", default="resnet18", choices=["resnet18", "dinov2-s", "gsam2-head"],
                        help="gsam2-head: the Grounded SAM2 head, on SAM2 embeddings masked by recorded target masks")
    parser.add_argument("--attention", default="uni", choices=["uni", "bi"])
    parser.add_argument("--pooling", default="panorama", choices=["panorama", "view"],
                        help="average the attended tokens over the panorama (thesis) or per view")
    parser.add_argument("--image-size", default="224x224")
    parser.add_argument("--epochs", type=int, help="passes over the data (epochs, default 30)")
    parser.add_argument("--batch-size", type=int, help="samples per step (batch_size, default 8)")
    parser.add_argument("--lr", type=float, help="Adam's learning rate (lr, default 1e-4)")
    parser.add_argument("--holdout", type=float, help="fraction of episodes held out (holdout, default 0.1)")
    parser.add_argument("--stride", type=int, help="use every N-th step of each episode (stride, default 1)")
    parser.add_argument("--train-encoder", action="store_true", help="train the encoder too (slow on a CPU)")
    parser.add_argument("--resnet-weights", metavar="PATH")
    parser.add_argument("--dinov2-dir", metavar="PATH")
    parser.add_argument("--sam2-dir", metavar="PATH", help="gsam2-head: the SAM2 directory (the same one lm-export gets)")
    parser.add_argument("--no-object-box", action="store_true", help="gsam2-head: do not feed the object boxes to the head")
    parser.add_argument("--seed", type=int, help="seed of the split, the order and the weights (seed, default 0)")
    parser.add_argument("--cache", metavar="FILE", help="keep the frozen-encoder features here and reuse them next time")
    parser.add_argument("--no-token-norm", action="store_true",
                        help="do not standardise the encoder's tokens with statistics of the training set")
    parser.add_argument("--token-noise", type=float, metavar="SIGMA",
                        help="train on tokens with Gaussian noise of SIGMA token stds added (e.g. 0.2), so the head "
                             "keeps its decisions under an int8 encoder; default 0 (the thesis)")
    parser.add_argument("--int8-noise", type=float, metavar="K",
                        help="frozen ResNet18: add K times the static-int8 encoder's own token error of another "
                             "training frame to each view's tokens (4 met 99%% agreement on MAP 2, docs/int8.md), "
                             "so the head keeps its decisions under lm-export --precision int8; default 0")
    parser.add_argument("--int8-method", choices=CALIBRATION_METHODS, metavar="METHOD",
                        help="--int8-noise: the activation calibration of that int8 encoder, as lm-export's "
                             "quantization.method (default: configs/export.yaml's)")
    parser.add_argument("--config", metavar="FILE", help="YAML file layered over configs/train.yaml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set lr=3e-4")
    add_debug_flag(parser)
    return parser


def load_train_config(args: argparse.Namespace) -> TrainConfig:
    """configs/train.yaml, ``--config``, ``--set``, then the flags that name a key."""
    overrides = list(args.overrides) + [f"{key}={getattr(args, flag)}" for flag, key in TRAIN_FLAGS.items()
                                        if getattr(args, flag) is not None]
    if args.rig is not None:
        if args.recipe is None:
            raise UserError("--rig chooses the cameras a recipe renders: use it with --recipe object-centric or segmenter")
        overrides.append(f"{'recipe' if args.recipe == 'object-centric' else 'segmenter'}.rig={args.rig}")
    return load_config(TrainConfig, default_config_path("train"), args.config, overrides)


def int8_errors(settings: TrainConfig, method: str | None):
    """The token-error measurement ``--int8-noise`` trains on: lm-export's static-int8 encoder
    (configs/export.yaml's ``quantization``, ``method`` over its calibration) against the fp32 one."""
    from export.settings import ExportConfig
    from training.int8_noise import int8_error_bank

    quantization = load_config(ExportConfig, default_config_path("export")).quantization
    if method:
        quantization = dataclasses.replace(quantization, method=method)

    def measure(model, data, train_index):
        return int8_error_bank(model, data.views, data.goals, data.goal_index, train_index, quantization,
                               calibrate=settings.int8_noise_calibrate, samples=settings.int8_noise_samples)

    return measure


def run_segmenter_recipe(args: argparse.Namespace, settings: TrainConfig) -> int:
    from training.segmenter import segmenter_recipe

    if args.labels and args.data:
        raise UserError("--labels distils from a teacher's labels; DATA fine-tunes on recorded target masks: pass one")
    if args.data and not args.init:
        raise UserError("--recipe segmenter renders its own data; DATA fine-tunes an existing segmenter: add --init SEG.pt")
    if args.labels:
        from training.labels import read_labels_index

        read_labels_index(args.labels)  # refused before any rendering
    missing = [p for p in args.data if not Path(p).exists()]
    if missing:
        raise UserError(f"training data {missing[0]} does not exist: pass directories of .mcap episodes with target masks")
    out = check_output_file(args.output, "-o", make_parents=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    result = segmenter_recipe(out, settings.segmenter, lambda text: print(f"lm-train: {text}", file=sys.stderr),
                              Path(args.init) if args.init else None, [Path(p) for p in args.data],
                              Path(args.labels) if args.labels else None)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    best = next(h for h in result["history"] if h["epoch"] == result["selected_epoch"])
    against = " against the teacher on held-out recordings" if args.labels else ""
    chosen = (f"no epoch beat the segmenter it started from (held-out mask IoU{against} {best['held_out_mean_iou']:.3f}): "
              "wrote it unchanged; give it more or other recordings" if result["selected_epoch"] == 0 else
              f"selected epoch {result['selected_epoch']}: held-out mask IoU{against} {best['held_out_mean_iou']:.3f}")
    print(f"{chosen} (a constant mask: {result['constant_mask_iou']:.3f}); wrote {out} in {result['wall_time_s']:.0f} s")
    return 0


def run_recipe(args: argparse.Namespace) -> int:
    from sim.settings import load_sim_config
    from training.recipe import object_centric

    settings = load_train_config(args)
    if args.recipe == "segmenter":
        return run_segmenter_recipe(args, settings)
    if args.data:
        raise UserError("--recipe collects its own data: drop the DATA arguments")
    if args.init or args.labels:
        raise UserError(f"{'--init' if args.init else '--labels'} is for --recipe segmenter: drop it")
    out = check_output_file(args.output, "-o", make_parents=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    result = object_centric(out, settings.recipe, load_sim_config(), lambda text: print(f"lm-train: {text}", file=sys.stderr))
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    best = result["history"][result["selected_round"]]
    print(f"selected round {result['selected_round']}: held-out closed loop relaxed {best['held_out_relaxed']:.1%}, "
          f"strict {best['held_out_strict']:.1%}, step accuracy {best['held_out_step_accuracy']:.3f}; wrote {out} "
          f"in {result['wall_time_s']:.0f} s")
    return 0


def run(args: argparse.Namespace) -> int:
    from policy.config import PolicyConfig

    if args.recipe:
        return run_recipe(args)
    if args.init or args.labels:
        raise UserError(f"{'--init' if args.init else '--labels'} trains a segmenter: use it with --recipe segmenter")
    if not args.data:
        raise UserError("no training data: pass directories of .mcap episodes (lm-collect), or --recipe object-centric")
    from policy.train import load_episodes, plot_history, train

    settings = load_train_config(args)
    config = PolicyConfig(encoder=args.encoder, attention=args.attention, pooling=args.pooling,
                          image_size=parse_image_size(args.image_size), object_box=not args.no_object_box)
    out = check_output_file(args.output, "-o", make_parents=True)  # before minutes of decoding episodes
    if settings.int8_noise and (args.train_encoder or args.encoder not in STATIC_ENCODERS):
        raise UserError("--int8-noise models lm-export's static int8 encoder, a frozen ResNet18's: drop it with "
                        "--train-encoder or another encoder")
    missing = [p for p in args.data if not Path(p).exists()]
    if missing:
        raise UserError(f"training data {missing[0]} does not exist: pass directories of .mcap episodes written by lm-collect")
    began = time.monotonic()
    data = load_episodes([Path(p) for p in args.data], config.views, config.image_size, settings.stride,
                         target_masks=config.encoder == "gsam2-head")
    result = train(data, config, settings.epochs, settings.batch_size, settings.lr, settings.holdout, settings.seed,
                   args.train_encoder, out, args.resnet_weights, args.dinov2_dir,
                   log=lambda text: print(f"lm-train: {text}", file=sys.stderr),
                   cache=Path(args.cache) if args.cache else None, normalise_tokens=not args.no_token_norm,
                   sam2_dir=args.sam2_dir, token_noise=settings.token_noise, int8_noise=settings.int8_noise,
                   int8_errors=int8_errors(settings, args.int8_method) if settings.int8_noise else None)
    result["wall_time_s"] = time.monotonic() - began
    result["config"] = config.to_dict()
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    plot = plot_history(result["history"], out.with_suffix(".png"))
    best = result["history"][result["best_epoch"] - 1]
    print(f"best epoch {result['best_epoch']}: held-out all three {best['held_out_all_three']:.3f}, per head "
          + "/".join(f"{a:.3f}" for a in best["held_out_per_head"])
          + f"; wrote {out}" + (f", {plot}" if plot else "") + f" in {result['wall_time_s']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("lm-train", lambda: run(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
