"""Top-down trajectory plots and the centre-of-mass scatter of the thesis' Figure 5.1 (PNG)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from sim.metrics import COM_REFERENCE_WIDTH_PX, COM_THRESHOLD_PX


def plot_report(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write ``trajectories.png`` and ``com.png``; returns the paths (empty without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    goal = report["goal_pose"]
    fig, ax = plt.subplots(figsize=(6, 6))
    for episode in report["episodes"]:
        xs, ys = zip(*[(p[0], p[1]) for p in episode["path"]])
        ok = episode["score"]["relaxed"]
        ax.plot(xs, ys, color="tab:green" if ok else "tab:red", alpha=0.5, linewidth=1)
        ax.plot(xs[0], ys[0], "o", color="gray", markersize=2)
    ax.arrow(goal[0], goal[1], 0.25 * math.cos(goal[2]), 0.25 * math.sin(goal[2]), width=0.02, color="black")
    if "target_pose" in report:
        tx, ty = report["target_pose"][:2]
        ax.plot(tx, ty, "s", color="tab:blue", markersize=10, label="target")
    ax.set_aspect("equal")
    ax.set_title(f"{report['world']}: {Path(report['model']).name} (green: relaxed success)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    paths = [out_dir / "trajectories.png"]
    fig.savefig(paths[0], dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    goal_com = None
    for episode in report["episodes"]:
        com = episode.get("front_com_px")
        if com:
            ax.plot(com[0], com[1], "o", color="tab:red", markersize=3)
        goal_com = episode.get("goal_front_com_px") or goal_com
    if goal_com:
        ax.plot(goal_com[0], goal_com[1], "o", color="black", markersize=8)
        ax.add_patch(plt.Circle(goal_com, COM_THRESHOLD_PX, fill=False, linestyle="--"))
    ax.set_xlim(0, COM_REFERENCE_WIDTH_PX)
    ax.set_ylim(COM_REFERENCE_WIDTH_PX * 3 / 4, 0)
    ax.set_title("target centre of mass in the final front view (scaled to 640 px)")
    paths.append(out_dir / "com.png")
    fig.savefig(paths[1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths
