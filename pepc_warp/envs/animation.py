"""One Go1's rollout as a GIF or MP4: a stick figure of its links over the terrain, drawn with
matplotlib, for machines without an OpenGL renderer. ``play.py --record`` writes the full geometry
to USD instead."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pepc_warp.envs.coords import quat_rotate_np
from pepc_warp.robots import go1

FORMATS = {".gif": "pillow", ".mp4": "ffmpeg"}
"""File suffixes and the matplotlib movie writer each needs."""
CAPTURE_EVERY = 2
"""Control steps between frames (25 frames/s at the 50 Hz control step)."""
VIEW_HALF_WIDTH = 0.6
"""Half the side of the box the camera keeps around the trunk [m]."""
TERRAIN_CELL = 0.03
"""Spacing of the drawn terrain's samples [m] (stairs are 0.25-0.35 m deep)."""


def check_movie_path(path: str | Path) -> Path:
    """``path`` if its suffix names a format whose writer is installed; ``ValueError`` otherwise."""
    from matplotlib import animation

    path = Path(path)
    writer = FORMATS.get(path.suffix.lower())
    if writer is None:
        raise ValueError(f"animation file {path} must end in one of {sorted(FORMATS)}")
    if not animation.writers.is_available(writer):
        raise ValueError(f"writing {path.suffix} needs matplotlib's {writer!r} writer, not installed here (try .gif)")
    return path


class RolloutAnimation:
    """Records robot ``robot`` of a :class:`~pepc_warp.envs.Go1Env` every :data:`CAPTURE_EVERY` calls of
    :meth:`capture` (once per control step) and writes the frames with :meth:`save`."""

    def __init__(self, env, robot: int = 0, every: int = CAPTURE_EVERY):
        if not 0 <= robot < env.num_envs:
            raise ValueError(f"robot {robot} is not one of the env's {env.num_envs}")
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.env, self.robot, self.every = env, robot, every
        names = list(env.link_names)
        self._chains = [[names.index(f"{leg}_{part}") for part in ("hip", "thigh", "calf")] for leg in go1.LEGS]
        self._first = robot * env.bodies_per_world
        self._calls = 0
        self.frames: list[np.ndarray] = []
        """Per frame, the points (4 legs x [hip, thigh, calf, foot], 3) of the links [m], world frame."""
        self.times: list[float] = []

    def capture(self) -> None:
        """Call once per control step; keeps every ``every``-th state."""
        if self._calls % self.every == 0:
            body_q = self.env.state_0.body_q[self._first : self._first + self.env.bodies_per_world].numpy()
            chains = np.asarray(self._chains)
            pos, quat = body_q[chains, :3], body_q[chains, 3:]  # (4 legs, 3 links, 3 / 4)
            foot = pos[:, 2] + quat_rotate_np(quat[:, 2], np.asarray(go1.CALF_TO_FOOT, dtype=np.float32))
            self.frames.append(np.concatenate([pos, foot[:, None]], axis=1))
            self.times.append(self._calls * self.env.dt)
        self._calls += 1

    def _terrain(self, points: np.ndarray):
        """(X, Y, Z) of the terrain under the rollout's extent, every :data:`TERRAIN_CELL` (flat: z = 0)."""
        xy = points[..., :2].reshape(-1, 2)
        lo, hi = xy.min(0) - VIEW_HALF_WIDTH, xy.max(0) + VIEW_HALF_WIDTH
        xs, ys = (
            np.arange(lo[0], hi[0] + TERRAIN_CELL, TERRAIN_CELL),
            np.arange(lo[1], hi[1] + TERRAIN_CELL, TERRAIN_CELL),
        )
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        scanner = getattr(self.env, "scanner", None)
        if scanner is None:
            return X, Y, np.zeros_like(X)
        grid = np.stack([X.ravel(), Y.ravel()], axis=-1).astype(np.float32)
        return X, Y, np.asarray(scanner.terrain_height(grid)).reshape(X.shape)

    def save(self, path: str | Path, title: str = "") -> Path:
        """Write the frames to ``path`` (``.gif`` or ``.mp4``, :data:`FORMATS`) at the capture rate."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib import animation

        path = check_movie_path(path)
        if len(self.frames) < 2:
            raise ValueError(f"an animation needs at least 2 frames, {len(self.frames)} captured")
        points = np.stack(self.frames)  # (F, 4, 4, 3)
        X, Y, Z = self._terrain(points)
        fig = plt.figure(figsize=(5.0, 4.2))
        ax = fig.add_subplot(projection="3d")
        ground = []  # the terrain patch in view, redrawn with the camera (3-D axes do not clip surfaces)
        legs = [ax.plot([], [], [], "o-", color=f"C{i}", lw=2, ms=3)[0] for i in range(4)]
        (body,) = ax.plot([], [], [], "-", color="k", lw=3)
        label = ax.set_title("")
        ax.set_box_aspect((1.0, 1.0, 1.0))

        def draw(k: int):
            frame = points[k]
            for line, leg in zip(legs, frame, strict=True):
                line.set_data_3d(leg[:, 0], leg[:, 1], leg[:, 2])
            hips = frame[[0, 1, 3, 2, 0], 0]  # FL, FR, RR, RL: the trunk's outline through the hips
            body.set_data_3d(hips[:, 0], hips[:, 1], hips[:, 2])
            centre = frame[:, 0].mean(0)
            ax.set_xlim(centre[0] - VIEW_HALF_WIDTH, centre[0] + VIEW_HALF_WIDTH)
            ax.set_ylim(centre[1] - VIEW_HALF_WIDTH, centre[1] + VIEW_HALF_WIDTH)
            ax.set_zlim(centre[2] - 1.2 * VIEW_HALF_WIDTH, centre[2] + 0.8 * VIEW_HALF_WIDTH)
            i = np.abs(X[:, 0] - centre[0]) <= VIEW_HALF_WIDTH
            j = np.abs(Y[0] - centre[1]) <= VIEW_HALF_WIDTH
            while ground:
                ground.pop().remove()
            ground.append(ax.plot_surface(X[i][:, j], Y[i][:, j], Z[i][:, j], color="0.6", alpha=0.5, linewidth=0,
                                          antialiased=False, shade=True))  # fmt: skip
            label.set_text(f"{title}  t = {self.times[k]:.2f} s".strip())
            return [*legs, body, label]

        fps = 1.0 / (self.every * self.env.dt)
        movie = animation.FuncAnimation(fig, draw, frames=len(self.frames), interval=1e3 / fps, blit=False)
        movie.save(str(path), writer=FORMATS[path.suffix.lower()], fps=fps, dpi=80)
        plt.close(fig)
        return path
