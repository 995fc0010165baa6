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
    """(P, 3) velocity each action asks of its grabbed vertices at time t, and (P,) activity.

    See `randomize.py` for the profile: a half-sine horizontal carry by D, a lift to H and
    back, and a net press down by P, all over the window [t0, t0 + T].
    """
    T = params.duration
    u = (t - params.t0) / T
    active = (u >= 0.0) & (u < 1.0)
    s, c = xp.sin(np.pi * u), xp.cos(np.pi * u)
    horizontal = params.displacement * (np.pi / (2.0 * T) * s)[:, None]
    vertical = params.lift * (np.pi / T) * c - params.press * (np.pi / (2.0 * T)) * s
    v = xp.concatenate([horizontal, vertical[:, None]], axis=-1)
    return xp.where(active[:, None], v, 0.0), active


def grab_velocity(params, t, qvel, xp=np):
    """The vertex velocities (3N,) after the grab at time t.

    Args:
      params: one world's WorldParams.
      t: simulated time, seconds.
      qvel: (3N,) vertex velocities.
      xp: the array namespace.

    Returns:
      (3N,) velocities: unchanged where no action is active, blended to the weighted mean of
      the active actions' desired velocities where one is.
    """
    v_des, active = desired_velocity(params, t, xp)
    w = params.weights * active[:, None]                               # (P, N)
    total = xp.sum(w, axis=0)                                          # (N,)
    target = (w.T @ v_des) / xp.maximum(total, 1e-12)[:, None]         # (N, 3)
    g = xp.minimum(total, 1.0)[:, None]
    v = qvel.reshape(-1, 3)
    return (v + g * (target - v)).reshape(-1)
