"""A picture of one CPU-loop run (`deploy ... plot=run.png`): what a researcher looks at before
reading the JSON.

Six panels over the run's time, the fall marked on each: the commanded and measured body
velocity (vx, vy) and yaw rate; trunk height (true and estimated) over the controller's ground;
roll and pitch; the four feet's measured normal forces with their planned stance shaded; the
policy's compensation accelerations (Δα, Δa; zero for the baseline); the MPC's solve time per
tick. Reads the series `deploy.run` returns (`deploy.LOG_SHAPES`), its summary and the
attitude and heading velocity deploy derived from them; needs matplotlib (the dev or notebooks
extra). Numpy and matplotlib only: no controller, no loop.
"""
from __future__ import annotations

import numpy as np

from rlmpc_jax import files

FOOT_NAMES = ("FR", "FL", "RR", "RL")


def rollout_figure(series: dict, summary: dict, path, attitude, heading, mpc_times_s=None,
                   tick_every: int = 1, title: str = ""):
    """Writes the run's figure to `path` (.png); returns the path.

    attitude: (roll, pitch, yaw) (T,) each and heading: (vx, vy, yaw_rate) (T,) each, as the
    run's summary computed them (`deploy.trunk_attitude`, `deploy.heading_velocity`), so that
    the picture and the numbers agree. mpc_times_s: the MPC's time (s) per tick, in tick order,
    one tick every `tick_every` sim steps from step 0 (None: the panel says it was not
    recorded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series["time"].astype(np.float64)
    fall = summary.get("time_to_fall_s") if summary.get("fell") else None
    fig, axes = plt.subplots(6, 1, figsize=(10, 15), sharex=True)
    _velocity_panel(axes[0], t, series, heading)
    _height_panel(axes[1], t, series)
    _attitude_panel(axes[2], t, attitude)
    _feet_panel(axes[3], t, series)
    _action_panel(axes[4], t, series)
    _mpc_time_panel(axes[5], t, mpc_times_s, tick_every)
    for ax in axes:
        if fall is not None:
            ax.axvline(fall, color="r", lw=1.5, label=f"fall at {fall:.2f} s")
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="upper left", fontsize=7, ncol=4)
    status = (f"fell at {fall:.2f} s ({summary.get('fall_reason')})" if fall is not None
              else "no fall")
    fig.suptitle((title + "\n" if title else "") + status, fontsize=10)
    fig.tight_layout()
    path = files.write_figure(path, fig, dpi=90)
    plt.close(fig)
    return path


def _velocity_panel(ax, t, series: dict, heading) -> None:
    """The body velocity and yaw rate against their commands. t: (T,); heading: (vx, vy,
    yaw_rate) (T,) each."""
    vx, vy, yaw_rate = heading
    cmd = series["command"].astype(np.float64)
    ax.plot(t, cmd[:, 0], "C0--", lw=1, label="vx command")
    ax.plot(t, vx, "C0", lw=1, label="vx")
    ax.plot(t, cmd[:, 1], "C1--", lw=1, label="vy command")
    ax.plot(t, vy, "C1", lw=1, label="vy")
    ax.plot(t, cmd[:, 2], "C2--", lw=1, label="yaw rate command")
    ax.plot(t, yaw_rate, "C2", lw=1, label="yaw rate")
    ax.set_ylabel("m/s, rad/s")
    ax.set_title("body velocity and yaw rate")


def _height_panel(ax, t, series: dict) -> None:
    """The trunk's height, true and estimated, over the controller's ground and its command."""
    cmd = series["command"].astype(np.float64)
    ground = series["ground_height"].astype(np.float64)
    ax.plot(t, series["base_pos"][:, 2], "C0", lw=1, label="trunk z (true)")
    ax.plot(t, series["estimated_pos"][:, 2], "C1", lw=1, label="trunk z (estimate)")
    ax.plot(t, ground, "C7", lw=1, label="controller's ground")
    ax.plot(t, cmd[:, 3] + ground, "C0--", lw=1, label="height command over it")
    ax.set_ylabel("m")
    ax.set_title("trunk height")


def _attitude_panel(ax, t, attitude) -> None:
    """Roll and pitch in degrees. attitude: (roll, pitch, yaw) (T,) each, in rad."""
    roll, pitch, _ = attitude
    ax.plot(t, np.degrees(roll), "C0", lw=1, label="roll")
    ax.plot(t, np.degrees(pitch), "C1", lw=1, label="pitch")
    ax.set_ylabel("deg")
    ax.set_title("attitude")


def _feet_panel(ax, t, series: dict) -> None:
    """Each foot's measured normal force, stacked, with its planned stance shaded."""
    forces = series["contact_forces"].astype(np.float64)
    planned = series["planned_contacts"].astype(np.float64)
    top = max(float(forces[:, :, 2].max(initial=0.0)), 1.0)
    for k, name in enumerate(FOOT_NAMES):
        offset = k * 1.1 * top
        ax.fill_between(t, offset, offset + planned[:, k] * top, color=f"C{k}", alpha=0.15,
                        lw=0)
        ax.plot(t, offset + forces[:, k, 2], f"C{k}", lw=0.8, label=f"{name} normal force")
    ax.set_ylabel("N (stacked)")
    ax.set_title("feet: measured normal force, planned stance shaded")


def _action_panel(ax, t, series: dict) -> None:
    """The policy's action: Δα (rad/s², solid) and Δa (m/s², dashed), (T, ≥6)."""
    action = series.get("action")
    if action is not None and len(action):
        for k, name in enumerate(("Δα x", "Δα y", "Δα z")):
            ax.plot(t, action[:, k], f"C{k}", lw=1, label=name + " (rad/s²)")
        for k, name in enumerate(("Δa x", "Δa y", "Δa z")):
            ax.plot(t, action[:, 3 + k], f"C{k}--", lw=1, label=name + " (m/s²)")
    else:
        ax.text(0.5, 0.5, "no action recorded", ha="center", transform=ax.transAxes)
    ax.set_title("the policy's compensation accelerations (zero: the baseline)")


def _mpc_time_panel(ax, t, mpc_times_s, tick_every: int) -> None:
    """The MPC's time per tick (ms), one tick every `tick_every` steps of t."""
    if mpc_times_s is not None and len(mpc_times_s):
        ticks = np.asarray(mpc_times_s, np.float64) * 1e3
        tick_t = t[::tick_every][: len(ticks)]
        ax.plot(tick_t, ticks[: len(tick_t)], "C0.", ms=2, label="MPC step (build + solve)")
    else:
        ax.text(0.5, 0.5, "not recorded", ha="center", transform=ax.transAxes)
    ax.set_ylabel("ms")
    ax.set_xlabel("time (s)")
    ax.set_title("MPC time per tick")
