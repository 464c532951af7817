"""Camera frame to bundle input: time and pixel difference of the ways to shrink one view.

    python -m bench.resize [--world map2] [--frames 4] [--size 224]

Renders camera-sized (480x640) frames of a mock world and shrinks every view to the bundle's
size in one thread: OpenCV's area resize in one go (the reference), halved by a box average and
then area-averaged, and the runtime's own ``prepare_view`` (halved, then bilinear). Prints the
milliseconds a view and the mean / largest |grey-level| difference from the reference.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np


def halve_then_area(size: int):
    def resize(image: np.ndarray) -> np.ndarray:
        half = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
        return cv2.resize(half, (size, size), interpolation=cv2.INTER_AREA)
    return resize


def main() -> None:
    from bench.lm_bench import render_samples
    from drivers.base import VIEWS
    from runtime.preprocess import prepare_view

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="map2")
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    samples, where = render_samples(args.world, args.frames, VIEWS)
    images = [image for current, _ in samples for image in current.values()]
    size = args.size
    ways = {
        "area in one go (reference)": lambda image: cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA),
        "halve, then area": halve_then_area(size),
        "prepare_view (runtime)": lambda image: prepare_view(image, (size, size)),
    }
    reference = [ways["area in one go (reference)"](image).astype(np.int16) for image in images]
    print(f"{len(images)} views of {where}, {images[0].shape[0]}x{images[0].shape[1]} -> {size}x{size}, one thread")
    for name, resize in ways.items():
        start = time.perf_counter()
        for _ in range(args.repeats):
            for image in images:
                resize(image)
        ms = (time.perf_counter() - start) / (args.repeats * len(images)) * 1e3
        diffs = [np.abs(resize(image).astype(np.int16) - ref) for image, ref in zip(images, reference)]
        print(f"{name:28s} {ms:6.3f} ms a view   |diff| mean {np.mean([d.mean() for d in diffs]):.3f} "
              f"max {max(int(d.max()) for d in diffs)}")


if __name__ == "__main__":
    main()
