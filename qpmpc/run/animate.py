"""GIF animations of closed-loop runs: the robot as an oriented body, its predicted horizon and
the reference (``qpmpc simulate ... --animate OUT.gif``; needs matplotlib and Pillow).

The predicted horizon is the unicycle rolled out from the measured pose under the controller's
predicted inputs, so it works for every controller that reports ``predicted_inputs`` (none is
drawn where they are NaN, e.g. the law baselines) and for every plant.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..core.errors import QpmpcError
from ..model.models import unicycle_step

#: Robot outline for the drawing: length, width [m].
BODY_SIZE = (0.5, 0.35)
#: The Husky's footprint (Clearpath: 990 x 670 mm), centred on its base origin.
HUSKY_SIZE = (0.99, 0.67)


def robot_points(result) -> dict:
    """What to draw of the robot of ``result``: ``body (K+1, 3)`` the poses the body outline is
    drawn at, ``size`` (length, width) [m], ``label`` of its path, and on a robot with a tracked
    point apart from its centre (the Husky) ``tracked (K+1, 3)``: the pose the controller
    measured, drawn as a marked point."""
    base = result.extras.get("base_pose")
    if base is None:
        return {"body": result.pose, "size": BODY_SIZE, "label": "robot", "tracked": None}
    return {
        "body": np.asarray(base),
        "size": HUSKY_SIZE,
        "label": "base origin (centre)",
        "tracked": result.pose,
    }


def add_animate_argument(p: argparse.ArgumentParser) -> None:
    """Add ``--animate OUT.gif`` to ``simulate``."""
    p.add_argument(
        "--animate",
        metavar="OUT.gif",
        help="write a GIF of the run: robot, predicted horizon, reference (matplotlib + "
        "Pillow; default: none)",
    )


def _writer_modules():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.animation import PillowWriter
        from PIL import Image  # noqa: F401  (PillowWriter needs it)
    except ImportError:
        raise QpmpcError(
            "--animate needs matplotlib and Pillow: pip install 'qpmpc[plot]'"
        ) from None
    return plt, PillowWriter


def animate_requested(args) -> bool:
    """True when ``--animate`` was given; checks its suffix and the writer's packages first."""
    path = getattr(args, "animate", None)
    if not path:
        return False
    if Path(path).suffix.lower() != ".gif":
        raise QpmpcError(f"--animate must name a .gif file, got {path!r}")
    _writer_modules()
    return True


class RecordingController:
    """Wraps a controller and keeps, per step, the predicted inputs ``(N, 2)`` (or None).

    Every other attribute is the wrapped controller's.
    """

    def __init__(self, controller) -> None:
        self._inner = controller
        self.predictions: list[np.ndarray | None] = []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def reset(self) -> None:
        self.predictions.clear()
        if hasattr(self._inner, "reset"):
            self._inner.reset()

    def step(self, pose, t):
        res = self._inner.step(pose, t)
        u = getattr(res, "predicted_inputs", None)
        ok = u is not None and np.all(np.isfinite(u))
        self.predictions.append(np.array(u, dtype=float) if ok else None)
        return res

    def animate(self, result, path, **kw) -> Path:
        """:func:`animate_run` of ``result`` with the recorded predictions."""
        return animate_run(result, path, self.predictions, **kw)


def recording(controller, enabled: bool):
    """``RecordingController(controller)`` when ``enabled``, else ``controller`` itself."""
    return RecordingController(controller) if enabled else controller


def rollout(pose: np.ndarray, inputs: np.ndarray, dt: float) -> np.ndarray:
    """Unicycle poses ``(N+1, 3)`` from ``pose (3,)`` under ``inputs (N, 2)`` held ``dt`` each."""
    out = np.empty((inputs.shape[0] + 1, 3))
    out[0] = pose
    for j in range(inputs.shape[0]):
        out[j + 1] = unicycle_step(out[j], inputs[j], dt)
    return out


def body_outline(pose: np.ndarray, size=BODY_SIZE) -> np.ndarray:
    """Closed outline ``(6, 2)`` of the robot at ``pose``: a rectangle with a pointed nose,
    ``size = (length, width)`` [m]."""
    L, W = size
    pts = np.array(
        [[-L / 2, -W / 2], [L / 3, -W / 2], [L / 2, 0.0], [L / 3, W / 2], [-L / 2, W / 2]]
    )
    pts = np.vstack([pts, pts[:1]])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    return pts @ R.T + pose[:2]


def animate_run(
    result,
    path,
    predictions: list | None = None,
    fps: int = 10,
    max_frames: int = 150,
    title: str = "",
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write a GIF of ``result`` (a :class:`~qpmpc.run.simulation.SimulationResult`) to ``path``.

    ``predictions``: per step the predicted inputs ``(N, 2)`` or None; at most ``max_frames``
    evenly spaced frames at ``fps`` frames per second; ``title`` heads every frame;
    ``progress(i, n)`` is called after each of the ``n`` frames.
    """
    plt, PillowWriter = _writer_modules()
    path = Path(path)
    pose, ref = result.pose, result.reference
    draw_at = robot_points(result)
    body_pose, tracked = draw_at["body"], draw_at["tracked"]
    K = result.steps
    frames = np.unique(np.linspace(0, K, min(max_frames, K + 1)).round().astype(int))
    fig, ax = plt.subplots(figsize=(6, 6), layout="constrained")
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    pad = 0.6
    xs = np.concatenate([ref[:, 0], pose[:, 0], body_pose[:, 0]])
    ys = np.concatenate([ref[:, 1], pose[:, 1], body_pose[:, 1]])
    ax.set_xlim(xs.min() - pad, xs.max() + pad)
    ax.set_ylim(ys.min() - pad, ys.max() + pad)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    (trail,) = ax.plot([], [], "C0", lw=1.5, label=draw_at["label"])
    what = "predicted horizon" + (" (tracked point)" if tracked is not None else "")
    (horizon,) = ax.plot([], [], "C1.-", lw=1, ms=3, label=what)
    (body,) = ax.plot([], [], "C0", lw=2)
    (point,) = ax.plot([], [], "C3o", ms=4, label="tracked point" if tracked is not None else None)
    (target,) = ax.plot([], [], "ks", ms=5, label="reference now")
    ax.legend(loc="upper right", fontsize=8)
    label = ax.set_title(title)

    def draw(k: int):
        trail.set_data(body_pose[: k + 1, 0], body_pose[: k + 1, 1])
        o = body_outline(body_pose[k], draw_at["size"])
        body.set_data(o[:, 0], o[:, 1])
        if tracked is not None:
            point.set_data([tracked[k, 0]], [tracked[k, 1]])
        target.set_data([ref[k, 0]], [ref[k, 1]])
        pred = predictions[k] if predictions is not None and k < len(predictions) else None
        if pred is not None:
            r = rollout(pose[k], pred, result.dt)
            horizon.set_data(r[:, 0], r[:, 1])
        else:
            horizon.set_data([], [])
        t = result.t[k] if k < K else result.t[-1] + result.dt
        label.set_text(f"{title}  t = {t:.1f} s".strip())
        return trail, horizon, body, point, target, label

    draw(int(frames[-1]))
    fig.canvas.draw()
    fig.set_layout_engine("none")  # lay out once, with the widest title: frames redraw only
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi=72):
        for i, k in enumerate(frames):
            draw(int(k))
            writer.grab_frame()
            if progress is not None:
                progress(i + 1, len(frames))
    plt.close(fig)
    return path


__all__ = [
    "HUSKY_SIZE",
    "RecordingController",
    "add_animate_argument",
    "animate_requested",
    "animate_run",
    "body_outline",
    "recording",
    "robot_points",
    "rollout",
]
