"""Top-down trajectory plots and the centre-of-mass scatter of the thesis' Figure 5.1 (PNG)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from sim.metrics import COM_REFERENCE_WIDTH_PX, COM_THRESHOLD_PX


def _pyplot():
    """matplotlib's pyplot on the file-only backend, or None where the [sim] extra is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def draw_plan(ax, plan: list[dict]) -> None:
    """The room seen from above: each footprint of ``SceneRenderer.footprints`` in its colour."""
    from matplotlib.patches import Circle, Rectangle
    from matplotlib.transforms import Affine2D

    for item in plan:
        colour = (*item["rgba"][:3], 0.35 if not item["target"] else 0.8)
        if item["shape"] == "box":
            half_x, half_y = item["size"]
            patch = Rectangle((-half_x, -half_y), 2 * half_x, 2 * half_y, color=colour, linewidth=0)
            patch.set_transform(Affine2D().rotate(item["yaw"]).translate(item["x"], item["y"]) + ax.transData)
        else:
            patch = Circle((item["x"], item["y"]), item["size"][0], color=colour, linewidth=0)
        ax.add_patch(patch)


def draw_paths(ax, episodes: list[dict], goal, target=None, plan: list[dict] | None = None) -> None:
    """Each episode's path (green: relaxed success, red: not), its start, the goal pose and the target."""
    if plan:
        draw_plan(ax, plan)
    for episode in episodes:
        xs, ys = zip(*[(p[0], p[1]) for p in episode["path"]])
        ax.plot(xs, ys, color="tab:green" if episode["relaxed"] else "tab:red", alpha=0.5 if len(episodes) > 5 else 0.9,
                linewidth=1 if len(episodes) > 5 else 1.8)
        ax.plot(xs[0], ys[0], "o", color="gray", markersize=2 if len(episodes) > 5 else 5)
    ax.arrow(goal[0], goal[1], 0.25 * math.cos(goal[2]), 0.25 * math.sin(goal[2]), width=0.02, color="black")
    if target is not None:
        ax.plot(target[0], target[1], "s", color="tab:blue", markersize=10, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_paths(out: str | Path, title: str, episodes: list[dict], goal, target=None,
               plan: list[dict] | None = None) -> Path | None:
    """One PNG of ``episodes`` (``{"path": [[x, y, yaw], ...], "relaxed": bool}``) over the room's plan."""
    plt = _pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_paths(ax, episodes, goal, target, plan)
    ax.set_title(f"{title} (green: relaxed success)")
    out = Path(out)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_report(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write ``trajectories.png`` and ``com.png``; returns the paths (empty without matplotlib)."""
    plt = _pyplot()
    if plt is None:
        return []
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    episodes = [{"path": e["path"], "relaxed": e["score"]["relaxed"]} for e in report["episodes"]]
    paths = [plot_paths(out_dir / "trajectories.png", f"{report['world']}: {Path(report['model']).name}", episodes,
                        report["goal_pose"], report.get("target_pose"), report.get("plan"))]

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
