"""The simulation side's tunable numbers; the defaults live in ``configs/sim.yaml``.

``lm-eval`` and ``lm-collect`` run the robot side's loop, so their settings are the runtime's
(``configs/runtime.yaml``) plus the demonstration expert and the scoring (``configs/sim.yaml``),
in one tree: ``--set loop.rate_hz=...`` and ``--set expert.deadband_m=...`` both work.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated
from pathlib import Path

from configs import default_config_path
from configs.loader import load_config
from configs.schema import In, checked
from runtime.settings import RuntimeConfig
from sim.mask_noise import MaskNoiseConfig


@dataclass(frozen=True)
@checked("expert")
class ExpertConfig:
    # The expert moves along an axis while the goal is further than this (m) along it.
    deadband_m: Annotated[float, In(gt=0, le=1, unit="m")] = 0.05
    # ... and turns while the heading error exceeds this (deg).
    deadband_deg: Annotated[float, In(gt=0, le=90, unit="deg")] = 4.0



@dataclass(frozen=True)
@checked("eval")
class EvalConfig:
    # SR/OSR distance threshold (m): the relaxed translation tolerance.
    success_radius_m: Annotated[float, In(gt=0, le=10, unit="m")] = 0.30
    # Wait after an episode before reading the final pose (s): the last command's TTL.
    settle_s: Annotated[float, In(ge=0, le=60, unit="s")] = 0.7
    # Seconds to wait for the robot to report the reset pose and fresh frames.
    reset_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 5.0


@dataclass(frozen=True)
@checked("ray")
class RayConfig:
    """``ray:``: lm-eval --ray and lm-label --ray (sim/ray_engine.py)."""

    # CPUs and GPUs each task holds (num_gpus 1 runs one teacher per GPU on a GPU cluster).
    num_cpus: Annotated[float, In(gt=0, le=1024)] = 1.0
    num_gpus: Annotated[float, In(ge=0, le=64)] = 0.0
    # Tasks submitted at once; the rest wait until one finishes.
    max_in_flight: Annotated[int, In(ge=1, le=1_000_000)] = 64


@dataclass(frozen=True)
class SimConfig(RuntimeConfig):
    """The runtime's settings with the expert's and the evaluation's."""

    expert: ExpertConfig = field(default_factory=ExpertConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    mask_noise: MaskNoiseConfig = field(default_factory=MaskNoiseConfig)
    ray: RayConfig = field(default_factory=RayConfig)


#: The shipped defaults files of ``SimConfig``, merged in this order.
DEFAULTS = ("runtime", "sim")


def load_sim_config(user_file: str | Path | None = None, overrides: list[str] | None = None) -> SimConfig:
    """configs/runtime.yaml and configs/sim.yaml, a user file over them, then ``--set`` overrides."""
    return load_config(SimConfig, [default_config_path(name) for name in DEFAULTS], user_file, overrides)
