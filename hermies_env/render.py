"""Top-down drawing of a vehicle: chassis, wheels at their steering angles and their
tyre forces (both coloured by friction utilisation), casters, the centre of rotation,
planned and actual paths.

Uses matplotlib (the ``plot`` extra). Rendering state lives here, not in the dynamics:
:class:`VehicleState` is a copy of what is drawn of one instant of a plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hermies_env.env import HermiesEnv
    from hermies_env.plant import VehiclePlant

#: Colour map of friction use |F| / (mu N): green at 0, red at 1 (the tyre slides).
FRICTION_CMAP = "RdYlGn_r"

#: Drawn length of a tyre force arrow per newton, m/N (1 m per kN).
FORCE_SCALE = 1e-3


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def wheel_to_world(vectors: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(N, 2) vectors in the wheel frames (rolling, lateral) turned into world coordinates;
    ``heading`` (N,) is each wheel's world heading, yaw plus steering angle (rad)."""
    v = np.asarray(vectors, dtype=float)
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)


@dataclass(frozen=True)
class VehicleState:
    """One instant of a plant's ground truth as :func:`draw_vehicle` draws it (copies)."""

    pose: np.ndarray
    """(3,) x, y, yaw of the reference point, m, m, rad."""
    steering: np.ndarray
    """(N,) true steering angles, rad."""
    utilization: np.ndarray
    """(N,) friction use |F| / (mu N) of the last physics step."""
    tyre_force: np.ndarray
    """(N, 2) tyre force on the chassis at each wheel, world coordinates, N."""
    caster_angles: np.ndarray
    """(C,) each caster fork's world heading, rad."""

    @classmethod
    def of(cls, plant: VehiclePlant) -> VehicleState:
        pose = plant.pose
        steering = np.array(plant.steering_angle, dtype=float)
        force = wheel_to_world(plant.contact.force, pose[2] + steering)
        return cls(pose, steering, np.array(plant.friction_utilization()), force, plant.caster_angle)


def draw_vehicle(
    ax,
    spec,
    pose,
    steering,
    utilization,
    plan=None,
    history=None,
    caster_angles=None,
    *,
    tyre_force=None,
    force_scale: float = FORCE_SCALE,
) -> None:
    """Draw one vehicle state on a matplotlib axis (world coordinates, metres).

    ``caster_angles``: each caster fork's world heading (rad); ``None`` draws the casters
    as their swivel axes only. ``tyre_force``: (N, 2) tyre forces on the chassis in
    world coordinates (N), drawn as arrows from the wheels, ``force_scale`` m per N
    long and coloured like the wheels by friction use; ``None`` draws none.
    """
    from matplotlib import colormaps
    from matplotlib.patches import Polygon

    x, y, yaw = (float(v) for v in pose)
    R = _rot(yaw)
    origin = np.array([x, y])
    ch = spec.chassis
    cx, cy = ch.center
    hl, hw = ch.length / 2, ch.width / 2
    corners = np.array([[cx + hl, cy + hw], [cx - hl, cy + hw], [cx - hl, cy - hw], [cx + hl, cy - hw]])
    ax.add_patch(Polygon(corners @ R.T + origin, closed=True, fc="#d9dde3", ec="#3b4252", lw=1.5, zorder=2))
    # heading arrow
    nose = np.array([cx + hl * 0.8, cy]) @ R.T + origin
    ax.annotate("", xy=nose, xytext=origin, arrowprops={"arrowstyle": "->", "color": "#3b4252"}, zorder=3)
    cmap = colormaps[FRICTION_CMAP]
    for i, w in enumerate(spec.wheels):
        p = np.asarray(w.position) @ R.T + origin
        th = yaw + float(steering[i])
        d = np.array([math.cos(th), math.sin(th)])
        n = np.array([-d[1], d[0]])
        r, half_w = w.radius, 0.05
        poly = [
            p + r * d + half_w * n,
            p - r * d + half_w * n,
            p - r * d - half_w * n,
            p + r * d - half_w * n,
        ]
        u = float(np.clip(utilization[i], 0.0, 1.0))
        ax.add_patch(Polygon(poly, closed=True, fc=cmap(u), ec="k", lw=1.0, zorder=4))
        ax.text(*(p + 0.12 * n + 0.05), str(i + 1), fontsize=8, zorder=5)
    if tyre_force is not None:
        at = np.asarray([w.position for w in spec.wheels], dtype=float) @ R.T + origin
        f = np.asarray(tyre_force, dtype=float) * force_scale
        colours = [cmap(float(np.clip(u, 0.0, 1.0))) for u in utilization]
        ax.quiver(
            at[:, 0],
            at[:, 1],
            f[:, 0],
            f[:, 1],
            color=colours,
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.008,
            edgecolor="k",
            linewidth=0.6,
            zorder=6,
        )
    for j, c in enumerate(spec.casters):
        p = np.asarray(c.position) @ R.T + origin
        ax.plot(*p, "o", ms=4, mfc="white", mec="#3b4252", zorder=4)
        if caster_angles is not None:
            phi = float(caster_angles[j])
            d = np.array([math.cos(phi), math.sin(phi)])
            contact = p - c.trail * d
            ax.plot(*np.stack([p, contact]).T, "-", color="#3b4252", lw=1.0, zorder=4)
            ax.plot(
                *np.stack([contact - 0.04 * d, contact + 0.04 * d]).T, "-", color="#4c566a", lw=3.0, zorder=4
            )
    if plan is not None:
        ax.plot(plan.pose[:, 0], plan.pose[:, 1], "--", color="#5e81ac", lw=1.2, label="planned", zorder=1)
        if plan.icr is not None:
            ax.plot(*plan.icr, "x", color="#bf616a", ms=8, mew=2, label="ICR (plan)", zorder=1)
    if history is not None and len(history) > 1:
        h = np.asarray(history)
        ax.plot(h[:, 0], h[:, 1], "-", color="#d08770", lw=1.5, label="actual", zorder=1)


class Renderer:
    """Renders a :class:`HermiesEnv` to an RGB array or a window."""

    def __init__(self, mode: str) -> None:
        import matplotlib

        if mode == "rgb_array":
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self.mode = mode
        self.plt = plt
        self.fig, self.ax = plt.subplots(figsize=(5, 5), dpi=100)
        if mode == "human":
            plt.ion()
            plt.show(block=False)

    def draw(self, env: HermiesEnv):
        ax = self.ax
        ax.clear()
        state = VehicleState.of(env.plant)
        util = state.utilization
        draw_vehicle(
            ax,
            env.vehicle,
            state.pose,
            state.steering,
            util,
            env.plan,
            env.history,
            state.caster_angles,
            tyre_force=state.tyre_force,
        )
        pts = [env.plan.pose[:, :2], np.asarray(env.history)[:, :2]]
        if env.plan.icr is not None:
            pts.append(np.asarray([env.plan.icr]))
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0) - 1.2, allp.max(axis=0) + 1.2
        span = float((hi - lo).max())
        mid = (lo + hi) / 2
        ax.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
        ax.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(
            f"{env.vehicle.name}  t = {env.k * env.dt:5.2f} s  peak |F|/muN = {util.max():.2f}", fontsize=9
        )
        ax.legend(loc="upper left", fontsize=7)
        self.fig.canvas.draw()
        if self.mode == "human":
            self.plt.pause(1.0 / env.metadata["render_fps"])
            return None
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return buf[:, :, :3].copy()

    def close(self) -> None:
        self.plt.close(self.fig)
