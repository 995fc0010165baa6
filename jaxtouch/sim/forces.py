"""The crumple phase's actions: a kinematic grab that drives vertices at a desired velocity.

At the start of every control chunk each grabbed vertex's velocity is blended towards its
action's desired velocity, v <- v + g (v_des - v), g = min(1, sum of the active grab
weights). A gripper holding a corner behaves like this: the corner follows the hand whatever
the weight of the cloth hanging from it. An applied-force servo cannot do that at a stable
explicit timestep: holding up a draped sheet by a 6-vertex corner needs gains that make the
force on a 0.5 g vertex stiffer than Euler integrates (measured: corner lifts of 0.25 m
reached 0.1 m). The velocity is then free during the chunk's steps, so contacts and
elasticity act on the grabbed region as on the rest.

Written against an array namespace `xp` (numpy for the C backend, jax.numpy for MJX-warp),
so the two backends apply the same formula to the same `WorldParams`.
"""

from __future__ import annotations

import numpy as np


def desired_velocity(params, t, xp=np):
    """(P, 3) velocity each action asks of its grabbed vertices at time t, and (P, 3) drive mask.

    See `randomize.py` for the profile: a half-sine horizontal carry by D, a lift to H, and a
    net press down by P, over the window [t0, t0 + T]. The way down after a lift is not
    driven (mask 0 on z): the carried region is let go vertically and falls onto whatever is
    below, since driving it down would push it through the floor where it lands early.
    """
    T = params.duration
    u = (t - params.t0) / T
    active = (u >= 0.0) & (u < 1.0)
    s, c = xp.sin(np.pi * u), xp.cos(np.pi * u)
    horizontal = params.displacement * (np.pi / (2.0 * T) * s)[:, None]
    vertical = params.lift * (np.pi / T) * xp.maximum(c, 0.0) - params.press * (np.pi / (2.0 * T)) * s
    v = xp.concatenate([horizontal, vertical[:, None]], axis=-1)
    drive_z = (c > 0.0) | (params.press > 0.0)
    mask = xp.stack([active, active, active & drive_z], axis=-1).astype(v.dtype)
    return v * mask, mask


def grab_velocity(params, t, qvel, xp=np):
    """The vertex velocities (3N,) after the grab at time t.

    Args:
      params: one world's WorldParams.
      t: simulated time, seconds.
      qvel: (3N,) vertex velocities.
      xp: the array namespace.

    Returns:
      (3N,) velocities: unchanged where no action drives a vertex (per axis), blended to the
      weighted mean of the driving actions' desired velocities where one does.
    """
    v_des, mask = desired_velocity(params, t, xp)
    w = params.weights[:, :, None] * mask[:, None, :]                  # (P, N, 3)
    total = xp.sum(w, axis=0)                                          # (N, 3)
    target = xp.sum(w * v_des[:, None, :], axis=0) / xp.maximum(total, 1e-12)
    g = xp.minimum(total, 1.0)
    v = qvel.reshape(-1, 3)
    return (v + g * (target - v)).reshape(-1)
