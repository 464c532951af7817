"""PyTorch side of lastmeter: the thesis' navigation policy and its checkpoint format.

Public API::

    from policy import PolicyConfig, build_policy, save_checkpoint, load_checkpoint
"""

from policy.checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from policy.config import PolicyConfig
from policy.model import HEADS, NavigationPolicy, build_policy

__all__ = [
    "CHECKPOINT_FORMAT",
    "HEADS",
    "NavigationPolicy",
    "PolicyConfig",
    "build_policy",
    "load_checkpoint",
    "save_checkpoint",
]
