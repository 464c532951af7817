"""``lm-run``'s tunable numbers as dataclasses; the defaults live in ``configs/runtime.yaml``.

The sections of the drivers (``zenoh``, ``mock``, ``spot``) are defined beside their drivers.

The defaults are the safe ones: slow speeds, a short command TTL, a frame-age limit, a
latency budget of one period, and an episode time limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from configs.schema import In, checked
from drivers.base import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED, MAX_STEP_M, MAX_STEP_RAD
from drivers.mock import MockConfig
from drivers.spot import SpotConfig
from drivers.zenoh_link import ZenohConfig
from runtime import int8_kernels
from runtime.alignment import AlignmentConfig
from runtime.target_track import TrackingConfig


#: Why the speed and step limits stop where they do.
CEILING = "the hard ceiling of drivers/base.py"


@dataclass(frozen=True)
@checked("inference")
class InferenceConfig:
    # Execution providers in order of preference; unavailable ones are skipped with a warning.
    providers: Annotated[tuple[str, ...], In(nonempty=True)] = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "OpenVINOExecutionProvider",
                                  "CPUExecutionProvider")
    # onnxruntime intra-op threads per session (0 = one per core).
    threads: Annotated[int, In(ge=0, le=256, zero="one per core")] = 0
    # Graph optimisation level: disable, basic, extended or all.
    optimization: Annotated[str, In(choices=("disable", "basic", "extended", "all"))] = "all"
    # Let idle worker threads spin; off by default because the encoder and head sessions
    # alternate on the same cores and a spinning idle pool steals them from the busy one.
    spinning: bool = False
    # Flush denormal floats to zero in the CPU kernels: a trained network's dead channels make
    # values below 1e-38 that x86 computes on far more slowly (the segmenter's four views: 14.5 ->
    # 12.4 ms on one core); they change no output beyond 1e-38.
    denormals_as_zero: bool = True
    # Warm-up inferences at start, so the first real step is not the slow one.
    warmup_runs: Annotated[int, In(ge=0, le=1000, why="each runs before the robot is reached")] = 3
    # TensorRT engine cache directory (empty = no cache).
    trt_cache_dir: str = ""
    # OpenVINO provider (the onnxruntime-openvino build): the device it runs on (CPU, GPU, NPU).
    openvino_device: str = "CPU"
    # Run a bundle's step.onnx (encoder + head, one session run a step) and goal.onnx (the
    # head's goal-only work, once an episode) where it has them; false: encoder.onnx + head.onnx.
    step_graph: bool = True
    # int8 bundles: onnxruntime's kernel for the convolutions (runtime/int8_kernels.py). gemm: its
    # QGEMM (AMX tiles where the CPU has them), indirect: its symmetric indirect convolution, auto:
    # gemm where the CPU has AMX-INT8. Same outputs either way.
    int8_conv: Annotated[str, In(choices=int8_kernels.CHOICES)] = "auto"
    # ... for the convolutions with at least this many weights per output channel (C_in * kh * kw).
    int8_gemm_min_depth: Annotated[int, In(ge=0)] = 1024
    # int8 bundles: a convolution whose input has a nonzero zero point (a ResNet's first, on the
    # image) gets uint8 weights, the same numbers, so onnxruntime runs its exact uint8 x uint8
    # kernel: on CPUs without VNNI or AMX its uint8 x int8 kernel's int16 sums saturate there
    # (runtime/int8_kernels.py). auto: where the CPU lacks them; on; off.
    int8_saturation_guard: Annotated[str, In(choices=int8_kernels.GUARD_CHOICES)] = "auto"
    # Threads that resize the views (0 = one per core, at most one per view; 1 = the calling thread).
    preprocess_threads: Annotated[int, In(ge=0, le=64, zero="one per core")] = 0
    # int8 bundles exported with a fallback margin: step their fp32 encoder instead where the int8
    # decision is a near tie (what the export's agreement check measured); false: int8 alone.
    int8_fallback: bool = True


@dataclass(frozen=True)
@checked("action")
class ActionConfig:
    # velocity: hold the command for ttl_s and re-send it every period;
    # displacement: one relative move per decision, as the thesis authors' robot code does.
    mode: Annotated[str, In(choices=("velocity", "displacement"))] = "velocity"
    # Speed per axis for a +-1 decision: forward (m/s), sideways (m/s), turning (rad/s).
    vx: Annotated[float, In(ge=0, le=MAX_LINEAR_SPEED, unit="m/s")] = 0.2
    vy: Annotated[float, In(ge=0, le=MAX_LINEAR_SPEED, unit="m/s")] = 0.2
    wz: Annotated[float, In(ge=0, le=MAX_ANGULAR_SPEED, unit="rad/s")] = 0.3
    # Limits of the commanded vector; a command above them is scaled down as a whole.
    max_linear_speed: Annotated[float, In(ge=0, le=MAX_LINEAR_SPEED, unit="m/s", why=CEILING)] = 0.25
    max_angular_speed: Annotated[float, In(ge=0, le=MAX_ANGULAR_SPEED, unit="rad/s", why=CEILING)] = 0.35
    # displacement mode: the size of one relative move (m, m, rad).
    step_x: Annotated[float, In(ge=0, le=MAX_STEP_M, unit="m", why=CEILING)] = 0.2
    step_y: Annotated[float, In(ge=0, le=MAX_STEP_M, unit="m", why=CEILING)] = 0.2
    step_yaw: Annotated[float, In(ge=0, le=MAX_STEP_RAD, unit="rad", why=CEILING)] = 0.2
    # displacement mode: the time one move may take (s); the robot stops at its end. Run the
    # loop at most at 1 / step_time_s Hz in this mode.
    step_time_s: Annotated[float, In(gt=0, le=10, unit="s")] = 1.0
    # Lifetime of every motion command (s): if the runtime dies, the robot stops by itself.
    ttl_s: Annotated[float, In(gt=0, le=5, unit="s", why="a dead runtime stops the robot within it")] = 0.6


@dataclass(frozen=True)
@checked("loop")
class LoopConfig:
    # Control rate (Hz).
    rate_hz: Annotated[float, In(gt=0, le=100, unit="Hz")] = 5.0
    # Latency budget of one step (ms); 0 = one period.
    budget_ms: Annotated[float, In(ge=0, le=10_000, unit="ms", zero="one period")] = 0.0
    # Steps to run (0 = until the episode ends).
    max_steps: Annotated[int, In(ge=0, le=10_000_000, zero="until the episode ends")] = 0
    # Before the robot moves, time this many steps on its first frames and refuse to start when
    # the median misses the budget, naming the rate the bundle can hold (0 = no check).
    startup_check_steps: Annotated[int, In(ge=0, le=100, zero="no check")] = 3
    # ... and refuse when that median takes more than this share of the budget: the rest is for
    # the slower steps, and a step over the budget stops the robot.
    startup_headroom: Annotated[float, In(gt=0, le=1, why="the share of the budget a median step may take")] = 0.8
    # Step records an episode keeps in memory, the newest (for its report and latency figures):
    # a run of any length stays bounded. 20,000 is 66 min at 5 Hz.
    keep_steps: Annotated[int, In(ge=1, le=10_000_000)] = 20_000

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def budget_s(self) -> float:
        return self.budget_ms / 1e3 if self.budget_ms > 0 else self.period_s


@dataclass(frozen=True)
@checked("safety")
class SafetyConfig:
    # A frame older than this (s) stops the robot.
    max_frame_age_s: Annotated[float, In(gt=0, le=10, unit="s")] = 0.5
    # This many consecutive steps over budget abort the episode.
    max_consecutive_misses: Annotated[int, In(ge=1, le=100)] = 3
    # Top-class probability under this stops the robot (0 = off).
    min_confidence: Annotated[float, In(ge=0, lt=1, zero="off")] = 0.0
    # Consecutive [1, 1, 1] decisions that end the episode as reached.
    stop_after: Annotated[int, In(ge=1, le=100)] = 2
    # Episode time limit (s).
    max_episode_s: Annotated[float, In(gt=0, le=86_400, unit="s")] = 100.0
    # Grounded encoders: consecutive steps without the target that end the episode (target_lost).
    max_lost_steps: Annotated[int, In(ge=1, le=1000)] = 3
    # A frame stamped further than this ahead of the runtime's clock (s) is invalid (a clock or
    # time-sync fault: its age would look fresh).
    max_frame_ahead_s: Annotated[float, In(ge=0, le=5, unit="s")] = 0.25


GROUNDING_SOURCES = ("auto", "detector", "segmenter", "oracle")


@dataclass(frozen=True)
@checked("grounding")
class GroundingConfig:
    # Grounded SAM2: a box is kept when its best prompt-token score exceeds this (the thesis: 0.4) ...
    box_threshold: Annotated[float, In(ge=0, le=1)] = 0.4
    # ... and some word of the prompt scores above this (the thesis: 0.45).
    text_threshold: Annotated[float, In(ge=0, le=1)] = 0.45
    # OWLv2 bundles: a patch's box is kept when its score for the prompt exceeds this.
    owlv2_threshold: Annotated[float, In(ge=0, le=1)] = 0.1
    # Where the target's masks come from: "auto" (the bundle's own stage: a Grounded SAM2 bundle's
    # detector, a geometry bundle's segmenter), "detector" (the detector and SAM2's decoder),
    # "segmenter" (a geometry bundle's category segmenter), or "oracle" (a simulator's
    # segmentation, lm-mock-robot --target-masks: evaluation only).
    source: Annotated[str, In(choices=GROUNDING_SOURCES)] = "auto"
    # Boxes in one view overlapping by more than this IoU are merged into the largest.
    merge_iou: Annotated[float, In(ge=0, le=1)] = 0.7
    # The authors' goal check: stop when IoU(goal box, box) > goal_iou and the masks' centres
    # differ by < goal_centre_dx_px in x (front view), on top of the policy's stop decisions.
    goal_check: bool = False
    goal_iou: Annotated[float, In(ge=0, le=1)] = 0.6
    goal_centre_dx_px: Annotated[float, In(gt=0, unit="px")] = 25.0
    # Segmenter: a pixel is the target's where the prompt's category has at least this probability;
    # a view's mask of fewer pixels than segmenter_min_pixels counts as not found.
    segmenter_threshold: Annotated[float, In(gt=0, lt=1)] = 0.5
    segmenter_min_pixels: Annotated[int, In(ge=1)] = 20
    # When no view shows the target, the segmenter looks again at each view's horizon band magnified
    # this many times, in 2 x zoom - 1 tiles (a chair 2 m off is a few pixels at its input size).
    segmenter_zoom: Annotated[int, In(choices=(0, 2, 3), zero="never")] = 2


@dataclass(frozen=True)
@checked("runtime")
class RuntimeConfig:
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    mock: MockConfig = field(default_factory=MockConfig)
    spot: SpotConfig = field(default_factory=SpotConfig)
    grounding: GroundingConfig = field(default_factory=GroundingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    # Seconds to wait for the robot's link (Zenoh liveliness) at start.
    connect_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 10.0
