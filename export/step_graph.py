"""``goal.onnx`` and ``step.onnx``: the policy split so that a step is one session run.

The two-graph contract (``encoder.onnx`` + ``head.onnx``) recomputes, every step, the head's
work that depends on the goal alone (the attention's key and value projections of the goal
tokens, the goal's share of the first decoder layer), and runs two sessions whose thread pools
take turns on the same cores. ``goal.onnx`` does the goal's share once per episode; ``step.onnx``
is the shipped encoder (fp32 or int8) composed with the rest of the head. Both are checked against
the two graphs they replace before the bundle is written, and so is an int8 bundle's
``step.fp32.onnx`` (its fp32 fallback encoder with the same rest of the head).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from export.graphs import (ENCODER_INPUT, GOAL_INPUT, HEAD_INPUTS, STEP_OUTPUTS, compose_step, export_goal_graphs,
                           goal_state_names)
from export.sessions import check_session
from export.settings import ParityConfig
from policy.config import PolicyConfig
from policy.model import NavigationPolicy
from configs.errors import UserError
from runtime.manifest import FALLBACK_STEP_FILE, GOAL_FILE, STEP_FILE


def has_step_graphs(config: PolicyConfig, head_precision: str) -> bool:
    """Image-encoder policies with an fp32 head get them; gsam2 heads (own runner) and int8/fp16 heads do not."""
    return config.encoder != "gsam2-head" and head_precision == "fp32"


def write_step_graphs(policy: NavigationPolicy, encoder: Path, staging: Path, opset: int,
                      fallback_encoder: Path | None = None) -> dict[str, Path]:
    """Export ``goal.onnx`` and compose ``step.onnx`` from ``encoder`` (the graph the bundle ships), and
    an int8 bundle's ``step.fp32.onnx`` from its ``fallback_encoder``."""
    step_head = staging / "step_head.onnx"
    try:
        goal, _ = export_goal_graphs(policy, staging / GOAL_FILE, step_head, opset)
        graphs = {"goal": goal, "step": compose_step(encoder, step_head, staging / STEP_FILE, policy.config.token_shape)}
        if fallback_encoder is not None:
            graphs["fallback_step"] = compose_step(fallback_encoder, step_head, staging / FALLBACK_STEP_FILE,
                                                   policy.config.token_shape)
    finally:
        step_head.unlink(missing_ok=True)
    return graphs


def step_io_names(config: PolicyConfig) -> dict[str, dict]:
    """The manifest's ``io_names`` entries of the two graphs."""
    names = list(goal_state_names(config))
    return {"goal": {"input": GOAL_INPUT, "outputs": names},
            "step": {"inputs": [ENCODER_INPUT, *names], "outputs": list(STEP_OUTPUTS)}}


def check_step_graphs(config: PolicyConfig, graphs: dict[str, Path], parity: ParityConfig) -> float:
    """Largest |logit difference| of goal + step against encoder + head on random views; raise past the tolerance."""
    sessions = {role: check_session(graphs[role], parity.threads) for role in ("encoder", "head", "goal", "step")}
    rng = np.random.default_rng(parity.seed)
    height, width = config.image_size
    shape = (1, *config.token_shape)
    names = goal_state_names(config)

    def views() -> np.ndarray:
        return rng.integers(0, 256, (len(config.views), height, width, 3), dtype=np.uint8)

    def tokens(images: np.ndarray) -> np.ndarray:
        return sessions["encoder"].run(None, {ENCODER_INPUT: images})[0].reshape(shape)

    goal_views = views()
    goal_tokens = tokens(goal_views)
    state = dict(zip(names, sessions["goal"].run(list(names), {GOAL_INPUT: goal_tokens})))
    worst, worst_tokens = 0.0, 0.0
    for _ in range(parity.samples):
        current = views()
        current_tokens = tokens(current)
        expected = sessions["head"].run(None, {HEAD_INPUTS[0]: current_tokens, HEAD_INPUTS[1]: goal_tokens})[0]
        logits, step_tokens = sessions["step"].run(list(STEP_OUTPUTS), {ENCODER_INPUT: current, **state})
        worst = max(worst, float(np.abs(logits - expected).max()))
        worst_tokens = max(worst_tokens, float(np.abs(step_tokens - current_tokens).max()))
    if worst > parity.max_abs_logit_diff or worst_tokens > parity.max_abs_logit_diff:
        raise UserError(f"{STEP_FILE} + {GOAL_FILE} disagree with encoder + head by {worst:.2e} in the logits "
                        f"(tokens {worst_tokens:.2e}; limit {parity.max_abs_logit_diff:.0e}), bundle not written: "
                        "report this with the checkpoint")
    return worst
