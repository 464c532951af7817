"""Past one machine: the same tasks as the local process pool, as Ray tasks (``pip install .[scale]``).

``ray.init()`` connects to the cluster that ``RAY_ADDRESS`` names, or starts a local instance
on 127.0.0.1 (no dashboard, nothing sent elsewhere). Each task asks for ``num_cpus`` and
``num_gpus`` (``ray:`` in configs/sim.yaml), so a GPU cluster runs the teacher's onnxruntime on
CUDA (its providers prefer CUDA where the worker has it). The results are what the local run
gives: each task writes the same file or returns the same value, whatever node ran it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator

from configs.errors import UserError
from sim.settings import RayConfig


def init_ray():
    """Ray, connected: to ``RAY_ADDRESS`` where it is set, else a local instance on this machine."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs Ray: pip install 'lastmeter[scale]' (or drop --ray for the local process pool)") from None
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=False)
        else:
            ray.init(include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1",
                     num_cpus=os.cpu_count())
    return ray


def ray_map(function: Callable, tasks: Iterable, config: RayConfig | None = None) -> Iterator[tuple[int, object]]:
    """``(i, function(tasks[i]))`` for every task, run as Ray tasks, as they finish (any order);
    at most ``max_in_flight`` are submitted at once, so a million frames do not all wait in the
    object store. A task's exception is raised here, as the local pool raises it."""
    config = config or RayConfig()
    ray = init_ray()
    remote = ray.remote(num_cpus=config.num_cpus, num_gpus=config.num_gpus, max_retries=0)(function)
    pending: dict = {}
    queue = iter(enumerate(tasks))

    def submit() -> None:
        for i, task in queue:
            pending[remote.remote(task)] = i
            return

    for _ in range(config.max_in_flight):
        submit()
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        index = pending.pop(done[0])
        try:
            result = ray.get(done[0])
        except ray.exceptions.RayTaskError as exc:  # the task's own exception (a UserError stays one line)
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise
        submit()
        yield index, result
