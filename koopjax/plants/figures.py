"""Figures of simulated trials: tip trajectories and pressures, and the scene geometry.

The scene is drawn with MuJoCo's offscreen renderer when an OpenGL context can be made
(set ``MUJOCO_GL=egl`` before MuJoCo is imported; the ``simulate`` command does), otherwise
with a matplotlib 3-D sketch of the same bodies.

Not jittable: draws and writes PNG files.
"""

from __future__ import annotations

import math
import pathlib
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from koopjax.plants.batch import TrialResult  # noqa: E402
from koopjax.plants.sim import GripperSim  # noqa: E402

_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def plot_trial(result: TrialResult, path, title: str | None = None) -> pathlib.Path:
    """Tip coordinates (mocap and truth), board pressures, duties and the lift of one trial.

    Args:
      result: a :class:`TrialResult` from :func:`koopjax.plants.batch.run_trial`.
      path: PNG file to write.
      title: figure title (default: trial name and metadata).

    Returns:
      The PNG path.
    """
    tr = result.trial
    has_lift = result.lift_trace is not None and len(result.lift_trace)
    rows = 4 if has_lift else 3
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.3 * rows), sharex=not has_lift)
    ax = axes[0]
    for i in range(3):
        for j, (coord, style) in enumerate((("x", ":"), ("y", "--"), ("z", "-"))):
            col = 3 * i + j
            ax.plot(tr.t, result.tips_true[:, col], style, color=_COLOURS[i], lw=1,
                    label=f"{coord}{i + 1}")
            ax.plot(tr.t, tr.X[:, col], ".", color=_COLOURS[i], ms=3)
    ax.set_ylabel("tip (mm, plate frame)")
    ax.legend(ncol=9, fontsize=6, loc="upper left")
    ax = axes[1]
    ax.plot(tr.t, result.pressures[:, 0], color="tab:purple", label="board 1 (fingers 1, 3)")
    ax.plot(tr.t, result.pressures[:, 1], color="tab:red", label="board 2 (finger 2)")
    ax.set_ylabel("pressure (kPa)")
    ax.legend(fontsize=7)
    ax = axes[2]
    ax.step(tr.t, tr.U[:, 0], where="post", color="tab:purple", label="u1")
    ax.step(tr.t, tr.U[:, 1], where="post", color="tab:red", label="u2")
    ax.set_ylabel("PWM duty")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7)
    if has_lift:
        ax = axes[3]
        lt = np.asarray(result.lift_trace)
        ax.plot(lt[:, 0], lt[:, 1], label="plate height")
        ax.plot(lt[:, 0], lt[:, 2], label="object centre height")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("height (mm)")
        if result.outcome is not None:
            ax.set_title(f"lift test: {'success' if result.outcome.success else 'failure'} "
                         f"({result.outcome.reason})", fontsize=9)
        ax.legend(fontsize=7)
    meta = tr.metadata
    fig.suptitle(title or f"{tr.name}: object {meta.get('object')}, {meta.get('plate')} plate", fontsize=10)
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


class Snapshot(NamedTuple):
    """The scene at one instant: a rendered frame (or None) and the geometry to sketch it."""

    label: str
    image: np.ndarray | None
    geoms: list          # (name, type, pos_mm (3,), R (3, 3), size_mm (3,))
    tips_mm: np.ndarray  # (3, 3) world positions of the tip sites


def _gl_backend() -> str:
    try:  # the backend MuJoCo chose at import time
        from mujoco.rendering.classic import gl_context
        return str(getattr(gl_context, "_MUJOCO_GL", "")).lower()
    except ImportError:
        import os
        return os.environ.get("MUJOCO_GL", "").lower()


def render_scene(sim: GripperSim, width: int = 480, height: int = 360) -> np.ndarray | None:
    """Renders the current scene offscreen; None when no headless OpenGL backend is active.

    Only the headless backends (EGL, OSMesa) are tried: MuJoCo fixes its backend when it is
    first imported, and its default (GLFW) can abort the process on a machine without a
    display instead of raising.
    """
    if _gl_backend() not in ("egl", "osmesa"):
        return None
    try:
        renderer = mujoco.Renderer(sim.model, height, width)
    except Exception:  # no GL context on this machine: caller falls back to matplotlib
        return None
    try:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = [0.0, 0.0, 0.07]
        cam.distance, cam.azimuth, cam.elevation = 0.42, 135.0, -18.0
        renderer.update_scene(sim.data, camera=cam)
        return renderer.render().copy()
    except Exception:
        return None
    finally:
        renderer.close()


def snapshot(sim: GripperSim, label: str, *, render: bool = True) -> Snapshot:
    """Captures the current scene of ``sim`` (a rendered frame if possible, and its geometry)."""
    m, d = sim.model, sim.data
    geoms = []
    for gid in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
        geoms.append((name, int(m.geom_type[gid]), d.geom_xpos[gid] * 1000, d.geom_xmat[gid].reshape(3, 3).copy(),
                      m.geom_size[gid] * 1000))
    tips = np.array([d.site_xpos[s] * 1000 for s in sim._ids["tips"]])
    return Snapshot(label, render_scene(sim) if render else None, geoms, tips)


def _sketch(ax, snap: Snapshot) -> None:
    """Matplotlib 3-D sketch of plate, fingers and object (world frame, mm)."""
    for name, kind, pos, R, size in snap.geoms:
        if name.startswith("f") and kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            a, b = pos - R[:, 2] * size[1], pos + R[:, 2] * size[1]
            ax.plot(*np.stack([a, b]).T, color="0.4", lw=5, solid_capstyle="round")
        elif name in ("plate_geom", "object_geom"):
            colour = "0.25" if name == "plate_geom" else "tab:orange"
            if kind == mujoco.mjtGeom.mjGEOM_BOX:
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
                pts = pos + corners @ R.T
                for i in range(8):
                    for j in range(i + 1, 8):
                        if bin(i ^ j).count("1") == 1:  # corners differing in one axis share an edge
                            ax.plot(*pts[[i, j]].T, color=colour, lw=1)
            else:
                radius = size[0]
                half = size[1] if kind == mujoco.mjtGeom.mjGEOM_CYLINDER else 0.0
                th = np.linspace(0, 2 * math.pi, 40)
                ring = np.stack([radius * np.cos(th), radius * np.sin(th), np.zeros_like(th)], 1)
                if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                    for rot in (np.eye(3), np.array([[1, 0, 0], [0, 0, 1], [0, 1, 0]]),
                                np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]])):
                        ax.plot(*(pos + ring @ rot.T @ R.T).T, color=colour, lw=1)
                else:
                    for z in (-half, half):
                        ax.plot(*(pos + (ring + [0, 0, z]) @ R.T).T, color=colour, lw=1)
    ax.scatter(*snap.tips_mm.T, color=_COLOURS, s=20, depthshade=False)
    ax.set_xlim(-90, 90)
    ax.set_ylim(-90, 90)
    ax.set_zlim(0, 180)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


def plot_scene(snapshots, path, *, prefer_render: bool = True) -> tuple[pathlib.Path, str]:
    """Draws scene snapshots side by side.

    Args:
      snapshots: list of :class:`Snapshot`.
      path: PNG file to write.
      prefer_render: use rendered frames where every snapshot has one.

    Returns:
      ``(path, "mujoco" | "matplotlib")``: which drawing was used.
    """
    use_render = prefer_render and all(s.image is not None for s in snapshots)
    fig = plt.figure(figsize=(4.2 * len(snapshots), 3.6))
    for k, snap in enumerate(snapshots):
        if use_render:
            ax = fig.add_subplot(1, len(snapshots), k + 1)
            ax.imshow(snap.image)
            ax.axis("off")
        else:
            ax = fig.add_subplot(1, len(snapshots), k + 1, projection="3d")
            _sketch(ax, snap)
        ax.set_title(snap.label, fontsize=9)
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path, "mujoco" if use_render else "matplotlib"
