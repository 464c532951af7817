"""Teacher labels for the segmenter: the robot's own recordings, masked offline by a large model.

``lm-label`` (``training.label_cli``) reads recordings, samples their steps (every ``stride``-th,
and not one that looks like the last one kept: a robot holding still gives the same views for
seconds), asks a teacher for each view's mask of the prompt's category and writes one file per
frame, atomically, so that a run stopped half-way resumes where it stopped. The filter then reads
the frames of each recording in order and refuses the labels it should not trust: a mask with a
low score, or one that jumps between neighbouring frames (appearing, vanishing or changing shape
away from the image's edge, where a chair seen from a moving robot does not). ``labels.json``
says what the teacher was, how many labels were kept and why the others were not.

Teachers (``TeacherSpec``):

* ``grounded``: a teacher bundle from ``lm-export --teacher --sam2-dir DIR --detector-dir DIR``
  (or a Grounded SAM2 policy bundle, its head unused; ``runtime.grounded.teacher``: Grounding DINO
  or OWLv2, then SAM2, on onnxruntime): every box the detector finds for the
  prompt, each box's SAM2 mask, their union (the segmenter is a category segmenter); the score is
  the best box's.
* ``stand-in``: the simulator's segmentation of every chair at the recorded pose (``/pose`` and the
  world in the recording's metadata, from ``lm-collect``), with ``--mask-noise`` (configs/sim.yaml)
  where asked, rendered by the rig that recorded it (the mock's cameras, or with ``lm-collect --rig
  spot`` Spot's body cameras through the driver's assembly). It stands in for a real teacher where
  none can be downloaded, and is named as one everywhere it appears. Recordings of evaluation
  worlds are refused.

Layout of an output directory::

    OUT/teacher.json                        the teacher, written before the first frame
    OUT/frames/<recording key>/<step>.npz   views, teacher masks and scores of one frame
    OUT/labels.json                         the teacher, the settings, the kept labels, the counts
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from configs.errors import UserError
from configs.schema import shown
from runtime.recording import RecordedStep
from sim.settings import RayConfig
from sim.world import RANDOM_WORLD_NAME  # how lm-collect's metadata names a randomised world
from training.settings import LabelConfig

#: Written into every frame file and labels.json; a directory of another format is refused.
LABELS_FORMAT = "lastmeter-labels-1"
#: The teachers ``lm-label --teacher`` knows.
TEACHERS = ("grounded", "stand-in")
#: Thumbnails for the near-duplicate check: each view shrunk to this (width, height), grey.
THUMBNAIL = (32, 24)


# -- recordings and sampling ---------------------------------------------------------------------

def recording_files(paths: Sequence[str | Path]) -> list[Path]:
    """The MCAP files named, directories expanded (sorted); one line refusing a path that holds none."""
    files: list[Path] = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            found = sorted(path.rglob("*.mcap"))
            if not found:
                raise UserError(f"{path} holds no .mcap recordings: record some with lm-run --record or lm-collect")
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise UserError(f"recording {path} does not exist: name .mcap files or directories of them")
    if not files:
        raise UserError("no recordings given: name .mcap files or directories of them (lm-run --record FILE)")
    return list(dict.fromkeys(files))


def recording_key(path: Path) -> str:
    """A name for the recording's frames that survives moving the file: its stem and a hash of its
    size and first MiB (two recordings called episode_0000.mcap in two directories differ)."""
    digest = hashlib.sha256(str(path.stat().st_size).encode())
    with open(path, "rb") as handle:
        digest.update(handle.read(1 << 20))
    return f"{path.stem}-{digest.hexdigest()[:10]}"


def camera_views(step: RecordedStep) -> dict[str, np.ndarray]:
    """The step's camera images, without the simulator's ``<view>_target`` mask streams."""
    return {v: image for v, image in step.views.items() if not v.endswith("_target") and image is not None}


def thumbnail(views: Mapping[str, np.ndarray]) -> np.ndarray:
    """The views side by side, each grey and shrunk to ``THUMBNAIL``, as float32 grey levels."""
    parts = []
    for view in sorted(views):
        image = views[view]
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        parts.append(cv2.resize(grey, THUMBNAIL, interpolation=cv2.INTER_AREA).astype(np.float32))
    return np.concatenate(parts, axis=1)


def sample_steps(steps: Iterable[RecordedStep], stride: int, min_change: float) -> Iterator[RecordedStep]:
    """Every ``stride``-th step that shows its camera views and differs from the last one kept by
    at least ``min_change`` grey levels on average (``thumbnail``): a deterministic choice, so a
    resumed run samples the same frames."""
    last = None
    for step in steps:
        views = camera_views(step)
        if step.index % stride or not views:
            continue
        thumb = thumbnail(views)
        if last is not None and last.shape == thumb.shape and float(np.abs(thumb - last).mean()) < min_change:
            continue
        last = thumb
        yield step


# -- what a teacher gives -------------------------------------------------------------------------

@dataclass
class ViewLabel:
    """A teacher's mask of the prompt's category in one view, and its confidence (the best box's
    score; 0 where it found nothing)."""

    mask: np.ndarray
    score: float


@dataclass
class FrameLabel:
    """One sampled frame: where it came from, its views and the teacher's label of each."""

    recording: str
    key: str
    index: int
    stamp_s: float
    views: dict[str, np.ndarray]
    labels: dict[str, ViewLabel]


@dataclass(frozen=True)
class TeacherSpec:
    """What builds a teacher in any process (the pool's workers, a Ray task): kind, bundle, prompt."""

    kind: str
    prompt: str
    bundle: str | None = None
    # The stand-in teacher's mask noise (sim.mask_noise.MaskNoiseConfig as a dict), None: exact masks.
    mask_noise: dict | None = None

    def describe(self) -> dict:
        """The teacher as labels.json and a distilled checkpoint record it."""
        if self.kind == "stand-in":
            noise = "exact masks" if self.mask_noise is None else f"mask noise {json.dumps(self.mask_noise, sort_keys=True)}"
            return {"kind": "stand-in", "name": f"simulator stand-in teacher ({noise})", "prompt": self.prompt}
        from runtime.manifest import TEACHER_FORMAT, read_manifest_json, sha256_file

        bundle = Path(self.bundle).resolve()
        what = "teacher bundle" if read_manifest_json(bundle).get("format") == TEACHER_FORMAT else "bundle"
        return {"kind": "grounded", "name": f"Grounded SAM2 {what} {bundle}", "prompt": self.prompt,
                "bundle": str(bundle), "manifest_sha256": sha256_file(bundle / "manifest.json")}

    def build(self):
        if self.kind == "grounded":
            return GroundedTeacher(Path(self.bundle), self.prompt)
        if self.kind == "stand-in":
            from sim.mask_noise import MaskNoiseConfig

            return SimulatorTeacher(None if self.mask_noise is None else MaskNoiseConfig(**self.mask_noise))
        raise UserError(f"teacher {self.kind!r} is not one of {', '.join(TEACHERS)}")


def check_teacher(spec: TeacherSpec) -> None:
    """Refuse, before any frame is read, a teacher that cannot label: no prompt, or a bundle that
    is not a Grounded SAM2 one."""
    if not spec.prompt or not spec.prompt.strip():
        raise UserError("the teacher needs the target's category: pass --prompt 'chair'")
    if spec.kind == "grounded":
        if not spec.bundle:
            raise UserError("a Grounded SAM2 teacher needs its bundle directory (lm-export --teacher --sam2-dir DIR "
                            "--detector-dir DIR -o TEACHER)")
        from runtime.grounded.teacher import verify_teacher

        verify_teacher(Path(spec.bundle))


class GroundedTeacher:
    """The open-vocabulary detector and SAM2 of a teacher bundle or a Grounded SAM2 policy bundle,
    on onnxruntime (``runtime.grounded.teacher``); greyscale views are given to it as RGB."""

    def __init__(self, bundle: Path, prompt: str) -> None:
        from runtime.grounded.teacher import Teacher

        self.teacher = Teacher(bundle, prompt)

    def label(self, episode_info: Mapping[str, str], step: RecordedStep) -> dict[str, ViewLabel]:
        views = camera_views(step)
        names = sorted(views)
        images = [np.repeat(views[n][..., None], 3, axis=2) if views[n].ndim == 2 else views[n] for n in names]
        return {name: ViewLabel(mask, score) for name, (mask, score) in self.teacher.masks(images, names).items()}


class SimulatorTeacher:
    """A stand-in teacher: the simulator's masks of every chair at the recorded pose, optionally
    with mask noise drawn from a seed of the recording and step (the same labels in any order, on
    any worker)."""

    def __init__(self, noise) -> None:
        self.noise = noise
        self._made: tuple[tuple[str, tuple[int, int]], object] | None = None  # the last world's renderer
        self._rig = None  # (SpotCameras, SpotRig) of the last Spot-rig recording

    def _renderer(self, world_name: str, size: tuple[int, int]):
        if self._made is None or self._made[0] != (world_name, size):
            if self._made is not None and not self._made[0][0].startswith(RANDOM_WORLD_NAME):
                self._made[1].close()  # (the procedural scene's renderer is the process's, kept by sim.procedural)
            self._made = ((world_name, size), stand_in_renderer(world_name, size))
        return self._made[1]

    def _masks(self, episode_info: Mapping[str, str], views: Mapping[str, np.ndarray], pose) -> dict[str, np.ndarray]:
        """Every chair's mask in each recorded view at ``pose``, rendered by the rig that recorded it:
        the mock's cameras, or Spot's body cameras through the driver's assembly (``--rig spot``)."""
        spot = spot_cameras(episode_info)
        if spot is None:
            renderer = self._renderer(episode_info["world"], next(iter(views.values())).shape[:2])
            return {view: renderer.target_mask(view, *pose, category=True) for view in views}
        from sim.spot_rig import spot_world_renderer

        if self._rig is None or self._rig[0] != spot:
            self._rig = (spot, spot.rig())
        rig = self._rig[1]
        masks = rig.target_masks(spot_world_renderer(rig, episode_info["world"]), *pose, category=True)
        for view, image in views.items():
            if view not in masks or masks[view].shape != image.shape[:2]:
                raise UserError(f"{episode_info['recording']}'s view {shown(view)} is {image.shape[1]}x{image.shape[0]}, "
                                f"not as Spot's rig ({spot.describe()}) assembles it: record it again with lm-collect "
                                "--rig spot")
        return masks

    def label(self, episode_info: Mapping[str, str], step: RecordedStep) -> dict[str, ViewLabel]:
        from sim.mask_noise import noisy_mask

        if step.pose is None:
            raise UserError(f"{episode_info['recording']} has no /pose before step {step.index}: the stand-in "
                            "teacher renders the recorded pose, so label lm-collect recordings with it")
        views = camera_views(step)
        rng = np.random.default_rng([self.noise.seed if self.noise else 0, zlib.crc32(episode_info["key"].encode()),
                                     step.index])
        masks = self._masks(episode_info, views, step.pose)
        labels = {}
        for view in sorted(views):
            mask = masks[view]
            if self.noise is not None:
                mask = noisy_mask(mask, self.noise, rng)
            labels[view] = ViewLabel(mask, 1.0 if mask.any() else 0.0)
        return labels




def spot_cameras(episode_info: Mapping[str, str]):
    """The Spot cameras a recording was made with (``lm-collect --rig spot``'s metadata), or None
    for the mock's; a recording whose rig the stand-in does not know is refused in one line."""
    from sim.spot_rig import SpotCameras

    rig = episode_info.get("rig", "mock")
    if rig == "mock":
        return None
    spot = SpotCameras.parse(episode_info.get("spot_cameras", "")) if rig == "spot" else None
    if spot is None:
        raise UserError(f"{episode_info['recording']} was recorded with the rig {shown(rig)} "
                        f"({shown(episode_info.get('spot_cameras', ''))}), which the stand-in teacher cannot render: "
                        "it renders lm-collect's --rig mock and --rig spot")
    return spot


def random_world(world_name: str):
    from sim.procedural import RandomWorld

    return RandomWorld.sample(int(world_name[len(RANDOM_WORLD_NAME):]))


def stand_in_renderer(world_name: str, size: tuple[int, int]):
    """The renderer of a recorded world (``lm-collect``'s metadata: ``MAP 1`` or ``random world S``)
    for the stand-in teacher; evaluation worlds are refused (they are never trained on)."""
    from drivers.base import VIEWS
    from sim.scene import SceneRenderer
    from sim.world import load_world

    check_stand_in_world(world_name, Path("a recording"))
    if world_name.startswith(RANDOM_WORLD_NAME):  # one procedural scene per process, re-made per seed
        from sim.procedural import procedural_renderer

        renderer = procedural_renderer(size)
        random_world(world_name).apply(renderer)
        return renderer
    world = load_world(world_name)
    placed = {world.target_body: world.target_pose} if world.target_pose else None
    return SceneRenderer(world.scene, size, VIEWS, body_poses=placed, target_body=world.target_body,
                         others=world.others)


def recording_info(path: Path, spec: TeacherSpec) -> dict[str, str]:
    """What the teacher needs to know of a recording (its path, key, world), refusing in one line a
    recording the teacher cannot label (the stand-in needs the world that was recorded)."""
    from runtime.recording import recording_metadata

    info = {"recording": str(path), "key": recording_key(path), **recording_metadata(path)}
    if spec.kind == "stand-in":
        if not info.get("world"):
            raise UserError(f"{path} names no world in its metadata: the stand-in teacher renders the recorded world, "
                            "so label lm-collect recordings with it (or use --teacher grounded)")
        check_stand_in_world(info["world"], path)
        spot_cameras(info)
    return info


def check_stand_in_world(world_name: str, path: Path) -> None:
    """A world the stand-in teacher may render: a randomised one by its seed, or a training world."""
    from sim.world import EVALUATION_WORLDS, HELD_OUT_RANDOM_SEEDS, HELD_OUT_RANDOM_SEEDS_TEXT, WORLD_NAMES, whole_number

    if world_name.startswith(RANDOM_WORLD_NAME):
        seed = world_name[len(RANDOM_WORLD_NAME):]
        if not whole_number(seed):
            raise UserError(f"{path} names the world {world_name[:60]!r}: not 'random world <seed>'; record it again")
        if int(seed) in HELD_OUT_RANDOM_SEEDS:
            raise UserError(f"{path} is a recording of {world_name}, one of lm-eval's held-out sweep worlds "
                            f"({HELD_OUT_RANDOM_SEEDS_TEXT}): its frames are "
                            "never trained on, so label recordings of other seeds")
        return
    name = world_name.lower().replace(" ", "")
    if name in EVALUATION_WORLDS:
        raise UserError(f"{path} is a recording of {world_name}, an evaluation world: its frames are never trained "
                        "on, so label recordings of map1 or of randomised worlds (lm-collect --world random)")
    if name not in WORLD_NAMES:
        raise UserError(f"{path} names the world {world_name[:60]!r}, which the simulator does not know: the stand-in "
                        "teacher labels lm-collect recordings of map1 or of randomised worlds")


# -- frame files ----------------------------------------------------------------------------------

def frame_path(out: Path, key: str, index: int) -> Path:
    return out / "frames" / key / f"{index:06d}.npz"


def write_frame(path: Path, frame: FrameLabel, teacher: str) -> None:
    """One frame's file, written to a temporary name and renamed: a stopped run leaves no half file."""
    arrays = {}
    for view, image in frame.views.items():
        arrays[f"image/{view}"] = image
        arrays[f"mask/{view}"] = frame.labels[view].mask.astype(bool)
    meta = {"format": LABELS_FORMAT, "recording": frame.recording, "key": frame.key, "index": frame.index,
            "stamp_s": frame.stamp_s, "teacher": teacher,
            "scores": {v: float(label.score) for v, label in frame.labels.items()}}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=".part-", suffix=".npz")
    try:
        with os.fdopen(handle, "wb") as stream:
            np.savez_compressed(stream, **arrays)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def read_frame(path: Path) -> FrameLabel:
    """A frame file back; one that does not read, or holds other than lm-label writes, is refused
    in one line naming it."""
    try:
        with np.load(path) as data:
            meta = json.loads(bytes(data["meta"]).decode())
            arrays = {name: data[name] for name in data.files if name != "meta"}
    except Exception as exc:
        raise UserError(f"{path} is not a readable label file ({type(exc).__name__}): delete it and run lm-label "
                        "again (it labels that frame anew)") from None
    if not isinstance(meta, dict) or meta.get("format") != LABELS_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise UserError(f"{path} is a label file of format {shown(found)}, not {LABELS_FORMAT}: label again")
    problem = frame_problem(meta, arrays)
    if problem:
        raise UserError(f"{path}: {problem}: delete the file and run lm-label again (it labels that frame anew)")
    views = {name.split("/", 1)[1]: image for name, image in arrays.items() if name.startswith("image/")}
    labels = {v: ViewLabel(arrays[f"mask/{v}"], float(meta["scores"][v])) for v in views}
    return FrameLabel(meta["recording"], meta["key"], meta["index"], float(meta["stamp_s"]), views, labels)


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def frame_problem(meta: dict, arrays: Mapping[str, np.ndarray]) -> str | None:
    """What a frame file holds that ``write_frame`` does not write, or None: the one declaration of
    a frame file's contents (its meta's fields, an 8-bit image per view with a boolean mask of its
    size and a score in [0, 1])."""
    if not isinstance(meta.get("recording"), str) or not isinstance(meta.get("key"), str) or not meta["key"]:
        return "its recording or recording key is not named"
    index = meta.get("index")
    if not isinstance(index, int) or isinstance(index, bool) or index < 0:
        return "its step index is not a whole number"
    if not _number(meta.get("stamp_s")):
        return "its time stamp is not a number"
    scores = meta.get("scores")
    if not isinstance(scores, dict):
        return "its scores are not a mapping of view to score"
    for name, array in arrays.items():
        kind, _, view = name.partition("/")
        if kind not in ("image", "mask") or not view:
            return f"it holds an array {shown(name)} that is neither a view's image nor its mask"
        other = f"{'mask' if kind == 'image' else 'image'}/{view}"
        if other not in arrays:
            return f"view {shown(view)} has its {kind} but no {other.split('/')[0]}"
        if kind == "mask":
            continue
        mask, score = arrays[other], scores.get(view)
        if (array.dtype != np.uint8 or array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3)
                or min(array.shape[:2], default=0) == 0 or mask.dtype != np.bool_ or mask.shape != array.shape[:2]
                or not _number(score) or not 0.0 <= score <= 1.0):
            return f"view {shown(view)} is not an 8-bit image with a mask of its size and a score in [0, 1]"
    return None


# -- the filter -----------------------------------------------------------------------------------

def label_verdict(label: ViewLabel, previous: ViewLabel | None, config: LabelConfig) -> str | None:
    """None to keep a view's label, else why not: "low score" (a mask the teacher is unsure of; a
    view where it found nothing is kept as a negative) or "jump" (against the same view one labelled
    frame before: shapes that differ, centre on centre, or a mask that appears or vanishes away from
    the image's edge, where a chair seen from a moving robot enters and leaves)."""
    pixels = int(label.mask.sum())
    if pixels and label.score < config.min_score:
        return "low score"
    if previous is None or previous.mask.shape != label.mask.shape:
        return None
    before = int(previous.mask.sum())
    if pixels < config.min_pixels and before < config.min_pixels:
        return None
    if pixels < config.min_pixels or before < config.min_pixels:
        present = label.mask if pixels >= config.min_pixels else previous.mask
        return None if touches_edge(present) else "jump"
    return None if centred_iou(label.mask, previous.mask) >= config.min_neighbour_iou else "jump"


def touches_edge(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def centred_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two masks after moving ``b`` so that its centre lies on ``a``'s: their shapes compared,
    not their places (a robot that turns moves a chair across a view without changing it). Where
    either touches the image's edge, the masks are cut to the rows and columns both can show."""
    ya, xa = np.nonzero(a)
    yb, xb = np.nonzero(b)
    dx, dy = float(xa.mean() - xb.mean()), float(ya.mean() - yb.mean())
    height, width = a.shape
    moved = cv2.warpAffine(b.astype(np.uint8), np.float32([[1, 0, dx], [0, 1, dy]]), (width, height),
                           flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)
    if touches_edge(a) or touches_edge(b):  # a part outside one view: compare what both can show
        seen = cv2.warpAffine(np.ones_like(b, np.uint8), np.float32([[1, 0, dx], [0, 1, dy]]), (width, height),
                              flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)
        a = a & seen
        moved = moved & seen
    union = int((a | moved).sum())
    return 1.0 if union == 0 else int((a & moved).sum()) / union


# -- labelling ------------------------------------------------------------------------------------

@dataclass
class LabelRun:
    """What ``label_recordings`` did: frames labelled now, found from before, and the index."""

    labelled: int = 0
    resumed: int = 0
    index: dict = field(default_factory=dict)


_TEACHERS: dict = {}


def label_frame(task: tuple) -> str:
    """Label one frame and write its file (a worker process's or a Ray task's body); returns its path."""
    spec, info, step, path, teacher_name = task
    which = json.dumps(asdict(spec), sort_keys=True)
    if which not in _TEACHERS:  # one teacher per process, built at its first frame
        _TEACHERS.clear()
        _TEACHERS[which] = spec.build()
    labels = _TEACHERS[which].label(info, step)
    views = camera_views(step)
    write_frame(Path(path), FrameLabel(info["recording"], info["key"], step.index, step.stamp_s, views, labels),
                teacher_name)
    return path


def frame_tasks(files: Sequence[Path], spec: TeacherSpec, teacher_name: str, out: Path, config: LabelConfig,
                done: Callable[[Path], None]) -> Iterator[tuple]:
    """One task per sampled frame without a file yet; ``done`` is told of each that has one."""
    from runtime.recording import iter_steps

    for path in files:
        info = recording_info(path, spec)
        for step in sample_steps(iter_steps(path), config.stride, config.min_change):
            target = frame_path(out, info["key"], step.index)
            if target.is_file():
                done(target)
                continue
            yield spec, info, step, str(target), teacher_name


def label_recordings(files: Sequence[Path], spec: TeacherSpec, out: Path, config: LabelConfig,
                     ray: RayConfig | None = None, progress: Callable[[int, int, float], None] | None = None) -> LabelRun:
    """Label every sampled frame of ``files`` into ``out`` (resuming: frames with a file are not
    labelled again), then filter and write ``labels.json``. Frames go to this process, a pool of
    ``config.workers``, or, given ``ray``, one Ray task each."""
    import time

    run = LabelRun()
    teacher = spec.describe()
    check_resumable(out, teacher)

    def resumed(_path: Path) -> None:
        run.resumed += 1

    # Two passes over the recordings, so that no more than a few decoded frames are held at once
    # (an hour of four 480x640 views is some 13 GB): one counts the frames to label (for the ETA),
    # the other hands them out as they are read.
    total = sum(1 for _ in frame_tasks(files, spec, teacher["name"], out, config, resumed))
    tasks = frame_tasks(files, spec, teacher["name"], out, config, lambda _path: None)
    began = time.monotonic()
    for _ in run_tasks(label_frame, tasks, config.workers, ray, total):
        run.labelled += 1
        if progress:
            progress(run.labelled, total, time.monotonic() - began)
    run.index = filter_labels(out, teacher, config)
    return run


#: Tasks handed to a local pool at a time, per worker: enough to keep it busy, few enough to hold.
POOL_BATCH_PER_WORKER = 4


def run_tasks(function: Callable, tasks: Iterable, workers: int, ray: RayConfig | None = None,
              total: int | None = None) -> Iterator:
    """``function`` over ``tasks`` (read as they are needed), results in any order: here, on a
    process pool (``POOL_BATCH_PER_WORKER`` tasks a worker at a time), or on Ray (at most
    ``ray.max_in_flight`` at a time)."""
    if ray is not None:
        from sim.ray_engine import ray_map

        yield from (result for _, result in ray_map(function, tasks, ray))
    elif workers > 1 and (total is None or total > 1):
        import itertools
        import multiprocessing

        queue = iter(tasks)
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            while batch := list(itertools.islice(queue, workers * POOL_BATCH_PER_WORKER)):
                yield from pool.imap_unordered(function, batch)
    else:
        for task in tasks:
            yield function(task)


def check_resumable(out: Path, teacher: dict) -> None:
    """A directory labelled before by another teacher (or prompt) is not mixed with this one's:
    ``teacher.json``, written before the first frame, says whose frames are there (a run stopped
    before its ``labels.json`` leaves it too)."""
    mine = out / "teacher.json"
    if not mine.is_file():
        out.mkdir(parents=True, exist_ok=True)
        mine.write_text(json.dumps(teacher, indent=1) + "\n")
        return
    try:
        before = json.loads(mine.read_text())
        names = {k: before.get(k) for k in ("name", "prompt")}
    except (ValueError, AttributeError):
        raise UserError(f"{mine} is not a teacher record: pick another -o, or delete the directory") from None
    if names != {k: teacher[k] for k in ("name", "prompt")}:
        raise UserError(f"{out} holds labels by {names['name']} for {names['prompt']!r}, not by "
                        f"{teacher['name']} for {teacher['prompt']!r}: pick another -o")


def filter_labels(out: Path, teacher: dict, config: LabelConfig) -> dict:
    """Read every frame file in recording order, keep or refuse each view's label, write labels.json."""
    frames, counts = [], {"frames": 0, "views": 0, "kept": 0, "kept_with_target": 0, "low score": 0, "jump": 0}
    root = out / "frames"
    for directory in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        previous: dict[str, ViewLabel] = {}
        for path in sorted(directory.glob("[0-9]*.npz")):
            frame = read_frame(path)
            kept = []
            for view in sorted(frame.labels):
                reason = label_verdict(frame.labels[view], previous.get(view), config)
                counts["views"] += 1
                if reason is None:
                    kept.append(view)
                    counts["kept"] += 1
                    counts["kept_with_target"] += bool(frame.labels[view].mask.any())
                else:
                    counts[reason] += 1
            previous = frame.labels
            counts["frames"] += 1
            frames.append({"file": str(path.relative_to(out)), "recording": frame.recording, "key": frame.key,
                           "index": frame.index, "stamp_s": frame.stamp_s, "kept": kept})
    index = {"format": LABELS_FORMAT, "teacher": teacher, "settings": asdict(config), "counts": counts,
             "recordings": sorted({f["key"] for f in frames}), "frames": frames}
    temporary = out / ".labels.json.part"
    temporary.write_text(json.dumps(index, indent=1) + "\n")
    os.replace(temporary, out / "labels.json")
    return index


# -- reading labels back for training --------------------------------------------------------------

def read_labels_index(directory: str | Path) -> dict:
    """``labels.json`` of an ``lm-label`` output, refused in one line when it is missing or foreign."""
    path = Path(directory) / "labels.json"
    if not path.is_file():
        raise UserError(f"{directory} holds no labels.json: make it with lm-label RECORDINGS -o {directory}")
    try:
        index = json.loads(path.read_text())
    except ValueError:
        raise UserError(f"{path} is not JSON: run lm-label again into this directory") from None
    if not isinstance(index, dict) or index.get("format") != LABELS_FORMAT:
        raise UserError(f"{path} is not an lm-label index of format {LABELS_FORMAT}: run lm-label again")
    problem = index_problem(index)
    if problem:
        raise UserError(f"{path}: {problem}: run lm-label again into this directory (it rewrites the index)")
    return index


def index_problem(index: dict) -> str | None:
    """What is wrong with a labels.json's shape, or None: the teacher, the counts, every frame's
    file (inside the directory), recording key and kept views."""
    teacher, counts, frames = index.get("teacher"), index.get("counts"), index.get("frames")
    if not isinstance(teacher, dict) or not isinstance(teacher.get("name"), str):
        return "its teacher is not named"
    if not isinstance(counts, dict) or not all(isinstance(v, int) for v in counts.values()):
        return "its counts are not whole numbers"
    if not isinstance(frames, list):
        return "its frames are not a list"
    for i, entry in enumerate(frames):
        if not isinstance(entry, dict):
            return f"frame {i} is not an object"
        file, key, kept = entry.get("file"), entry.get("key"), entry.get("kept")
        if (not isinstance(file, str) or not file.isprintable() or Path(file).is_absolute() or ".." in Path(file).parts
                or not file.startswith("frames/")):
            return f"frame {i}'s file is not a path under frames/"
        if not isinstance(key, str) or not key or not key.isprintable():
            return f"frame {i} has no recording key"
        if not isinstance(kept, list) or not all(isinstance(v, str) for v in kept):
            return f"frame {i}'s kept views are not a list of names"
    return None


def labelled_views(directory: str | Path, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, list[str], dict]:
    """Every kept label of an ``lm-label`` directory at ``size`` (height, width): views (N, H, W, 3)
    uint8, masks (N, H, W) bool, the recording key of each row, and the index."""
    directory = Path(directory)
    index = read_labels_index(directory)
    images, masks, keys = [], [], []
    for entry in index["frames"]:
        if not entry["kept"]:
            continue
        frame = read_frame(directory / entry["file"])
        unknown = [view for view in entry["kept"] if view not in frame.views]
        if unknown:
            raise UserError(f"{directory / 'labels.json'} keeps view {shown(unknown[0])} of {entry['file'][:80]}, which "
                            "that frame does not hold: run lm-label again into this directory (it rewrites the index)")
        for view in entry["kept"]:
            image = frame.views[view]
            image = np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image
            images.append(cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA))
            masks.append(cv2.resize(frame.labels[view].mask.astype(np.uint8), (size[1], size[0]),
                                    interpolation=cv2.INTER_NEAREST) > 0)
            keys.append(entry["key"])
    if not images:
        raise UserError(f"{directory} has no kept labels (counts: {index['counts']}): label more recordings, or "
                        "loosen label.min_score / label.min_neighbour_iou")
    return np.stack(images), np.stack(masks), keys, index


def split_by_recording(keys: Sequence[str], share: float, seed: int, stream: int = 5,
                       too_few: str = "distillation needs labels from at least two recordings (one is held out "
                                      "to select on): label more recordings") -> np.ndarray:
    """A boolean row mask of the held-out rows: whole recordings, about ``share`` of them (at least
    one, and at least one left to train on), never frames of one recording on both sides. ``stream``
    keeps each user's draw its own (labels 5, recorded episodes 3); ``too_few``: the refusal."""
    names = sorted(set(keys))
    if len(names) < 2:
        raise UserError(too_few)
    rng = np.random.default_rng([seed, stream])
    count = min(len(names) - 1, max(1, math.floor(share * len(names) + 0.5)))
    held = set(rng.choice(names, count, replace=False).tolist())
    return np.asarray([k in held for k in keys])
