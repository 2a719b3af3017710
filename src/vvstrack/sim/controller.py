"""The drawer controller of the paper (Sect. V, eq. 8), closing the loop on the estimate.

The task error is ``tau = q1 - q1_d`` (drawer opening minus its target) and the controller asks for the
critically damped dynamics ``tau'' + 2 sqrt(kp) tau' + kp tau = 0``; with the hand holding the handle,
``q1'' ~= a_hand`` along the drawer axis, so the hand is accelerated by
``a = -kp (q1_hat - q1_d) - 2 sqrt(kp) v_hand``: q1 from the estimator (never the simulator), the rate
from the robot's own hand velocity, as a whole-body controller would have it. Acceleration and speed are
limited like a humanoid's arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class DrawerController:
    """Hand velocity along the drawer axis from the estimated opening and the commanded one.

    Args:
        kp: task stiffness [1/s^2] (damping 2 sqrt(kp): critically damped).
        max_speed: hand speed limit [m/s].
        max_acceleration: hand acceleration limit [m/s^2].
    """

    kp: float = 6.0
    max_speed: float = 0.12
    max_acceleration: float = 0.6
    velocity: float = field(default=0.0, init=False)

    def update(self, opening: float | None, target: float, dt: float) -> float:
        """The hand velocity for the next ``dt`` [s]; with no estimate (None) the hand brakes to a stop."""
        if opening is None or not math.isfinite(opening):
            acceleration = -self.velocity / max(dt, 1e-6)
        else:
            acceleration = -self.kp * (opening - target) - 2.0 * math.sqrt(self.kp) * self.velocity
        limit = self.max_acceleration
        acceleration = min(max(acceleration, -limit), limit)
        self.velocity = min(max(self.velocity + acceleration * dt, -self.max_speed), self.max_speed)
        return self.velocity
