"""Figures rendered headless to PNG with matplotlib."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from armfilter.scenes.scene import Obstacle, Scene
from armfilter.util.io import write_atomic


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FIGURE_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg", ".jpg": "jpg", ".jpeg": "jpg"}
"""What a figure's file name may end in, and the format matplotlib writes for it."""


def figure_format(path: str | Path) -> str:
    """The format for a figure's file name (FIGURE_FORMATS), or an ArmfilterError naming it."""
    from armfilter.errors import ArmfilterError

    suffix = Path(path).suffix.lower()
    if suffix not in FIGURE_FORMATS:
        raise ArmfilterError(f"{path}: a figure is written as {', '.join(FIGURE_FORMATS)}, got {suffix or 'no suffix'!r}")
    return FIGURE_FORMATS[suffix]


def save_figure(fig, path: str | Path) -> None:
    """Save a matplotlib figure through a temporary name, in the format its suffix names."""
    buf = io.BytesIO()
    fig.savefig(buf, format=figure_format(path), dpi=130, bbox_inches="tight")
    write_atomic(path, buf.getvalue())
    _pyplot().close(fig)


def _cube_faces(centre: np.ndarray, side: float) -> list[np.ndarray]:
    h = side / 2
    corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)]) + centre
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [corners[list(q)] for q in quads]


def _draw_obstacle(ax, ob: Obstacle, alpha: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rot, centre = ob.rotation(), np.asarray(ob.position)
    if ob.kind == "box":
        faces = [(f * np.asarray(ob.size)) @ rot.T + centre for f in _cube_faces(np.zeros(3), 1.0)]
        ax.add_collection3d(Poly3DCollection(faces, facecolor="tab:blue", edgecolor="navy", linewidth=0.2, alpha=alpha))
        return
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    if ob.kind == "sphere":
        pts = ob.size[0] * np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    else:
        r, h = ob.size
        pts = np.stack([r * np.cos(u), r * np.sin(u), (v / np.pi - 0.5) * h], axis=-1)
    pts = pts @ rot.T + centre
    ax.plot_surface(pts[..., 0], pts[..., 1], pts[..., 2], color="tab:blue", alpha=alpha, linewidth=0)


def show_voxels(scene: Scene, skeleton: np.ndarray, patch_origin: np.ndarray, patch: np.ndarray,
                resolution: float, title: str, path: str | Path) -> None:
    """The paper's Fig. 2: a body's patch, its colliding voxels as red cubes whose side is
    their depth, inside the scene (left) and close up (right).

    skeleton: (K, 3) points along the arm; patch: (S, S, S) values; patch_origin: first voxel.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt = _pyplot()
    fig = plt.figure(figsize=(12, 6))
    size = patch.shape[0]
    lo = patch_origin - resolution / 2
    hi = lo + size * resolution
    index = np.argwhere(patch > 0)
    cubes = [face for i, j, k in index
             for face in _cube_faces(patch_origin + np.array([i, j, k]) * resolution, float(patch[i, j, k]))]
    for n, zoom in enumerate((False, True)):
        ax = fig.add_subplot(1, 2, n + 1, projection="3d")
        for ob in scene.obstacles:
            _draw_obstacle(ax, ob, alpha=0.12 if zoom else 0.25)
        ax.plot(*skeleton.T, "-o", color="dimgray", markersize=3, linewidth=2, label="arm (link frames)")
        patch_faces = _cube_faces((lo + hi) / 2, size * resolution)
        ax.add_collection3d(Poly3DCollection(patch_faces, facecolor=(0, 0, 0, 0), edgecolor="green", linewidth=1))
        if cubes:
            ax.add_collection3d(Poly3DCollection(cubes, facecolor="red", edgecolor="darkred", linewidth=0.3))
        if zoom:
            margin = 0.05
            ax.set_xlim(lo[0] - margin, hi[0] + margin)
            ax.set_ylim(lo[1] - margin, hi[1] + margin)
            ax.set_zlim(lo[2] - margin, hi[2] + margin)
            ax.set_title(f"close up: {len(index)} of {size**3} voxels collide (cube side = depth)")
        else:
            ws_lo, ws_hi = np.asarray(scene.workspace[0]), np.asarray(scene.workspace[1])
            ax.set_xlim(ws_lo[0], ws_hi[0])
            ax.set_ylim(ws_lo[1], ws_hi[1])
            ax.set_zlim(min(ws_lo[2], -0.2), ws_hi[2])
            ax.set_title("scene, arm and patch (green)")
        ax.set_box_aspect((1, 1, 1) if zoom else tuple(np.ptp([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()], axis=1)))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    fig.suptitle(title)
    save_figure(fig, path)


def loss_curve(log: list[dict], path: str | Path) -> None:
    """Train and test MSE per epoch (the paper's Fig. 4), log scale."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    epochs = [e["epoch"] + 1 for e in log]
    ax.plot(epochs, [e["train_mse"] for e in log], "o-", label="train")
    ax.plot(epochs, [e["test_mse"] for e in log], "s-", label="test (held-out environments)")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (m^2)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def confusion_matrices(report: dict, path: str | Path) -> None:
    """Per-link and per-state confusion matrices side by side (counts and row shares)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, key, title in ((axes[0], "link", "per link"), (axes[1], "state", "per state (any link)")):
        c = report[key]
        cells = np.array([[c["TP"], c["FN"]], [c["FP"], c["TN"]]], dtype=float)
        share = cells / np.maximum(cells.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for (i, j), n in np.ndenumerate(cells):
            ax.text(j, i, f"{['TP', 'FN', 'FP', 'TN'][2 * i + j]}\n{int(n):,}\n{share[i, j]:.1%}", ha="center",
                    va="center", color="white" if share[i, j] > 0.5 else "black")
        ax.set_xticks([0, 1], ["predicted collision", "predicted free"])
        ax.set_yticks([0, 1], ["collision", "free"])
        ax.set_title(f"{title}: recall {c['recall']:.2%}, precision {c['precision']:.2%}")
    fig.suptitle(f"threshold {report['threshold']:g} m, {report['states']:,} states")
    save_figure(fig, path)


def threshold_sweep(rows: list[dict], path: str | Path, chosen: dict | None = None) -> None:
    """Recall and false-flag rate against the decision threshold, per link and per state."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    t = [r["threshold"] for r in rows]
    for key, style, label in (("link_recall", "b-", "recall, per link"), ("state_recall", "b--", "recall, per state"),
                              ("link_false_flag_rate", "r-", "free links flagged"),
                              ("state_false_flag_rate", "r--", "free states flagged")):
        ax.plot(t, [r[key] for r in rows], style, label=label)
    if chosen is not None:
        ax.axvline(chosen["threshold"], color="gray", linestyle=":", label=f"chosen threshold: {chosen['threshold']:g} m")
    ax.set_xlabel("threshold on predicted depth (m)")
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def scene_with_paths(scene: Scene, paths: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path,
                     title: str = "") -> None:
    """A scene once per entry of `paths` (label -> the arm at some waypoints, (K, n_bodies, 3)
    link-frame positions, and a tool path (M, 3)), side by side: one panel per planner mode."""
    plt = _pyplot()
    columns = min(len(paths), 3)
    rows = -(-len(paths) // columns)
    fig = plt.figure(figsize=(5 * columns, 4.5 * rows))
    for i, (label, (arm_frames, tool_path)) in enumerate(paths.items()):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        for ob in scene.obstacles:
            _draw_obstacle(ax, ob, alpha=0.25)
        for k, frames in enumerate(arm_frames):
            chain = np.concatenate([np.zeros((1, 3)), frames])
            shade = 0.25 + 0.6 * k / max(len(arm_frames) - 1, 1)
            ax.plot(*chain.T, "-o", color=(shade, shade, shade), markersize=2, linewidth=1.5)
        ax.plot(*tool_path.T, "-", color="red", linewidth=2)
        ax.set_xlim(-0.4, 1.0)
        ax.set_ylim(-0.7, 0.7)
        ax.set_zlim(0.0, 1.2)
        ax.set_box_aspect((1.4, 1.4, 1.2))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(label)
    fig.suptitle(title)
    save_figure(fig, path)


def plan_figure(scene: Scene, arm_frames: np.ndarray, tool_path: np.ndarray, times: np.ndarray,
                positions: np.ndarray, waypoint_times: np.ndarray, joint_names, path: str | Path,
                title: str = "") -> None:
    """One plan drawn: the scene (obstacles, and up to 5,000 of its clouds' points) with the arm at
    its waypoints ((K, n_bodies, 3) link-frame positions) and the tool's path (M, 3), beside the
    joint positions over time (times (N,), positions (N, dof)) with the waypoints' times marked."""
    plt = _pyplot()
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for ob in scene.obstacles:
        _draw_obstacle(ax, ob, alpha=0.25)
    for cloud in scene.clouds:
        points = cloud.points[:: max(1, len(cloud.points) // 5000)]
        ax.scatter(*points.T, s=0.5, color="tab:blue", alpha=0.3)
    for k, frames in enumerate(arm_frames):
        chain = np.concatenate([np.zeros((1, 3)), frames])
        shade = 0.25 + 0.6 * k / max(len(arm_frames) - 1, 1)
        ax.plot(*chain.T, "-o", color=(shade, shade, shade), markersize=2, linewidth=1.5)
    ax.plot(*tool_path.T, "-", color="red", linewidth=2)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("the arm at the waypoints, the tool's path (red)", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    for j, name in enumerate(joint_names):
        ax2.plot(times, positions[:, j], label=name)
    for t in waypoint_times:
        ax2.axvline(t, color="0.8", linewidth=0.8, zorder=0)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("joint position [rad]")
    ax2.set_title("joint positions (each motion from rest to rest)", fontsize=9)
    ax2.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path)
