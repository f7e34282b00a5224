"""Learning-rate schedule equal to torch's OneCycleLR with linear annealing.

torch places the phase boundaries at step ``pct_start * total - 1`` (peak) and
``total - 1`` (end): the rate climbs linearly from ``max_lr / div_factor`` at
step 0 to ``max_lr`` at the peak, then falls linearly to
``initial / final_div_factor`` at the last step.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["one_cycle"]


def one_cycle(max_lr, total_steps, pct_start=0.01, div_factor=25.0, final_div_factor=1e4):
    """optax-style schedule ``step -> lr`` (float32 scalar), as torch's
    ``OneCycleLR(..., anneal_strategy='linear', cycle_momentum=False)``.

    Steps at or past ``total_steps - 1`` keep the final rate (torch raises past
    ``total_steps``). With ``pct_start * total_steps == 1`` torch divides by zero;
    here the rate then starts at ``max_lr``.
    """
    initial = max_lr / div_factor
    final = initial / final_div_factor
    peak = float(pct_start * total_steps) - 1.0
    end = float(total_steps) - 1.0

    def ramp(t, t0, t1, a, b):
        # a*(t1-t)/(t1-t0) + b*(t-t0)/(t1-t0): both weights are exact integers over a
        # constant, so float32 keeps full relative precision down to the tiny final rates
        t = jnp.clip(t, t0, t1)
        return (a * (t1 - t) + b * (t - t0)) / (t1 - t0)

    def schedule(step):
        t = jnp.asarray(step, jnp.float32)
        up = ramp(t, 0.0, peak, initial, max_lr) if peak > 0 else jnp.float32(max_lr)
        down = ramp(t, peak, end, max_lr, final)
        return jnp.where(t <= peak, up, down)

    return schedule
