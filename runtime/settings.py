"""``lm-run``'s tunable numbers as dataclasses; the defaults live in ``configs/runtime.yaml``.

The sections of the drivers (``zenoh``, ``mock``, ``spot``) are defined beside their drivers.

The defaults are the safe ones: slow speeds, a short command TTL, a frame-age limit, a
latency budget of one period, and an episode time limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.base import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED, MAX_STEP_M, MAX_STEP_RAD
from drivers.mock import MockConfig
from drivers.spot import SpotConfig
from drivers.zenoh_link import ZenohConfig
from runtime import int8_kernels
from runtime.target_track import TrackingConfig


@dataclass(frozen=True)
class InferenceConfig:
    # Execution providers in order of preference; unavailable ones are skipped with a warning.
    providers: tuple[str, ...] = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "OpenVINOExecutionProvider",
                                  "CPUExecutionProvider")
    # onnxruntime intra-op threads per session (0 = one per core).
    threads: int = 0
    # Graph optimisation level: disable, basic, extended or all.
    optimization: str = "all"
    # Let idle worker threads spin; off by default because the encoder and head sessions
    # alternate on the same cores and a spinning idle pool steals them from the busy one.
    spinning: bool = False
    # Flush denormal floats to zero in the CPU kernels: a trained network's dead channels make
    # values below 1e-38 that x86 computes on far more slowly (the segmenter's four views: 14.5 ->
    # 12.4 ms on one core); they change no output beyond 1e-38.
    denormals_as_zero: bool = True
    # Warm-up inferences at start, so the first real step is not the slow one.
    warmup_runs: int = 3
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
    int8_conv: str = "auto"
    # ... for the convolutions with at least this many weights per output channel (C_in * kh * kw).
    int8_gemm_min_depth: int = 1024
    # int8 bundles: a convolution whose input has a nonzero zero point (a ResNet's first, on the
    # image) gets uint8 weights, the same numbers, so onnxruntime runs its exact uint8 x uint8
    # kernel: on CPUs without VNNI or AMX its uint8 x int8 kernel's int16 sums saturate there
    # (runtime/int8_kernels.py). auto: where the CPU lacks them; on; off.
    int8_saturation_guard: str = "auto"
    # Threads that resize the views (0 = one per core, at most one per view; 1 = the calling thread).
    preprocess_threads: int = 0
    # int8 bundles exported with a fallback margin: step their fp32 encoder instead where the int8
    # decision is a near tie (what the export's agreement check measured); false: int8 alone.
    int8_fallback: bool = True

    def __post_init__(self) -> None:
        if self.optimization not in ("disable", "basic", "extended", "all"):
            raise ValueError(f"inference.optimization must be disable, basic, extended or all, not {self.optimization!r}")
        if self.int8_conv not in int8_kernels.CHOICES:
            raise ValueError(f"inference.int8_conv must be one of {', '.join(int8_kernels.CHOICES)}, "
                             f"not {self.int8_conv!r}")
        int8_kernels.guards_saturation(self.int8_saturation_guard)  # raises for another value
        if self.threads < 0 or self.warmup_runs < 0 or self.int8_gemm_min_depth < 0 or self.preprocess_threads < 0:
            raise ValueError("inference.threads, warmup_runs, int8_gemm_min_depth and preprocess_threads must be >= 0")
        if not self.providers:
            raise ValueError("inference.providers must name at least one execution provider")


@dataclass(frozen=True)
class ActionConfig:
    # velocity: hold the command for ttl_s and re-send it every period;
    # displacement: one relative move per decision, as the thesis authors' robot code does.
    mode: str = "velocity"
    # Speed per axis for a +-1 decision: forward (m/s), sideways (m/s), turning (rad/s).
    vx: float = 0.2
    vy: float = 0.2
    wz: float = 0.3
    # Limits of the commanded vector; a command above them is scaled down as a whole.
    max_linear_speed: float = 0.25
    max_angular_speed: float = 0.35
    # displacement mode: the size of one relative move (m, m, rad).
    step_x: float = 0.2
    step_y: float = 0.2
    step_yaw: float = 0.2
    # displacement mode: the time one move may take (s); the robot stops at its end. Run the
    # loop at most at 1 / step_time_s Hz in this mode.
    step_time_s: float = 1.0
    # Lifetime of every motion command (s): if the runtime dies, the robot stops by itself.
    ttl_s: float = 0.6

    def __post_init__(self) -> None:
        if self.mode not in ("velocity", "displacement"):
            raise ValueError(f"action.mode must be velocity or displacement, not {self.mode!r}")
        for name in ("vx", "vy", "wz", "max_linear_speed", "max_angular_speed", "step_x", "step_y", "step_yaw"):
            if getattr(self, name) < 0:
                raise ValueError(f"action.{name} must be >= 0")
        for name, ceiling, unit in (("max_linear_speed", MAX_LINEAR_SPEED, "m/s"), ("max_angular_speed", MAX_ANGULAR_SPEED, "rad/s"),
                                    ("step_x", MAX_STEP_M, "m"), ("step_y", MAX_STEP_M, "m"), ("step_yaw", MAX_STEP_RAD, "rad")):
            if getattr(self, name) > ceiling:
                raise ValueError(f"action.{name} must be <= {ceiling:g} {unit}, the hard ceiling of drivers/base.py")
        if not 0 < self.ttl_s <= 5 or not 0 < self.step_time_s <= 10:
            raise ValueError("action.ttl_s must be in (0, 5] s and action.step_time_s in (0, 10] s")


@dataclass(frozen=True)
class LoopConfig:
    # Control rate (Hz).
    rate_hz: float = 5.0
    # Latency budget of one step (ms); 0 = one period.
    budget_ms: float = 0.0
    # Steps to run (0 = until the episode ends).
    max_steps: int = 0
    # Before the robot moves, time this many steps on its first frames and refuse to start when
    # the median misses the budget, naming the rate the bundle can hold (0 = no check).
    startup_check_steps: int = 3
    # ... and refuse when that median takes more than this share of the budget: the rest is for
    # the slower steps, and a step over the budget stops the robot.
    startup_headroom: float = 0.8
    # Step records an episode keeps in memory, the newest (for its report and latency figures):
    # a run of any length stays bounded. 20,000 is 66 min at 5 Hz.
    keep_steps: int = 20_000

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 100:
            raise ValueError("loop.rate_hz must be in (0, 100]")
        if self.budget_ms < 0 or self.max_steps < 0 or self.startup_check_steps < 0:
            raise ValueError("loop.budget_ms, loop.max_steps and loop.startup_check_steps must be >= 0")
        if self.keep_steps < 1:
            raise ValueError("loop.keep_steps must be >= 1")
        if not 0 < self.startup_headroom <= 1:
            raise ValueError("loop.startup_headroom must be in (0, 1], the share of the budget a median step may take")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def budget_s(self) -> float:
        return self.budget_ms / 1e3 if self.budget_ms > 0 else self.period_s


@dataclass(frozen=True)
class SafetyConfig:
    # A frame older than this (s) stops the robot.
    max_frame_age_s: float = 0.5
    # This many consecutive steps over budget abort the episode.
    max_consecutive_misses: int = 3
    # Top-class probability under this stops the robot (0 = off).
    min_confidence: float = 0.0
    # Consecutive [1, 1, 1] decisions that end the episode as reached.
    stop_after: int = 2
    # Episode time limit (s).
    max_episode_s: float = 100.0
    # Grounded encoders: consecutive steps without the target that end the episode (target_lost).
    max_lost_steps: int = 3
    # A frame stamped further than this ahead of the runtime's clock (s) is invalid (a clock or
    # time-sync fault: its age would look fresh).
    max_frame_ahead_s: float = 0.25

    def __post_init__(self) -> None:
        if self.max_frame_age_s <= 0:
            raise ValueError("safety.max_frame_age_s must be positive")
        if self.max_consecutive_misses < 1 or self.stop_after < 1:
            raise ValueError("safety.max_consecutive_misses and safety.stop_after must be >= 1")
        if not 0 <= self.min_confidence < 1:
            raise ValueError("safety.min_confidence must be in [0, 1)")
        if self.max_episode_s <= 0:
            raise ValueError("safety.max_episode_s must be positive")
        if self.max_lost_steps < 1:
            raise ValueError("safety.max_lost_steps must be >= 1")
        if not 0 <= self.max_frame_ahead_s <= 5:
            raise ValueError("safety.max_frame_ahead_s must be in [0, 5] s")


GROUNDING_SOURCES = ("auto", "detector", "segmenter", "oracle")


@dataclass(frozen=True)
class GroundingConfig:
    # Grounded SAM2: a box is kept when its best prompt-token score exceeds this (the thesis: 0.4) ...
    box_threshold: float = 0.4
    # ... and some word of the prompt scores above this (the thesis: 0.45).
    text_threshold: float = 0.45
    # OWLv2 bundles: a patch's box is kept when its score for the prompt exceeds this.
    owlv2_threshold: float = 0.1
    # Where the target's masks come from: "auto" (the bundle's own stage: a Grounded SAM2 bundle's
    # detector, a geometry bundle's segmenter), "detector" (the detector and SAM2's decoder),
    # "segmenter" (a geometry bundle's category segmenter), or "oracle" (a simulator's
    # segmentation, lm-mock-robot --target-masks: evaluation only).
    source: str = "auto"
    # Boxes in one view overlapping by more than this IoU are merged into the largest.
    merge_iou: float = 0.7
    # The authors' goal check: stop when IoU(goal box, box) > goal_iou and the masks' centres
    # differ by < goal_centre_dx_px in x (front view), on top of the policy's stop decisions.
    goal_check: bool = False
    goal_iou: float = 0.6
    goal_centre_dx_px: float = 25.0
    # Segmenter: a pixel is the target's where the prompt's category has at least this probability;
    # a view's mask of fewer pixels than segmenter_min_pixels counts as not found.
    segmenter_threshold: float = 0.5
    segmenter_min_pixels: int = 20

    def __post_init__(self) -> None:
        if not 0 < self.segmenter_threshold < 1 or self.segmenter_min_pixels < 1:
            raise ValueError("grounding.segmenter_threshold must be in (0, 1) and segmenter_min_pixels >= 1")
        for name in ("box_threshold", "text_threshold", "owlv2_threshold", "merge_iou", "goal_iou"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"grounding.{name} must be in [0, 1]")
        if self.goal_centre_dx_px <= 0:
            raise ValueError("grounding.goal_centre_dx_px must be positive")
        if self.source not in GROUNDING_SOURCES:
            raise ValueError(f"grounding.source must be one of {', '.join(GROUNDING_SOURCES)}, not {self.source!r}")


@dataclass(frozen=True)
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
    # Seconds to wait for the robot's link (Zenoh liveliness) at start.
    connect_timeout_s: float = 10.0
