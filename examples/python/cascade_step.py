"""A whole controller step in Python: a cascaded PD, written from scratch on plain floats.

Where ``pd.py`` writes only the law and leaves Kestrel's pipeline around it, this one writes the
whole step -- position loop, attitude references, attitude loop -- and uses Kestrel for two
things only: the reference at the tick (``tick.reference``, which the flight is scored against)
and the mixer and clamp (``tick.thrusts_for``). Its gains are its own table of the flight's
configuration, ``[controller.laws.cascade_step]``.

    kestrel fly --controller-exec v/bin/python --controller-arg examples/python/cascade_step.py
"""

import math

import kestrel

DEFAULTS = {
    "position_kp": 3.5,  # 1/s^2
    "position_kd": 4.0,  # 1/s
    "z_kp": 100.0,  # 1/s^2
    "z_kd": 40.0,  # 1/s
    "attitude_kp": 300.0,  # 1/s^2
    "attitude_kd": 40.0,  # 1/s
    "max_tilt": 0.5,  # rad
}


class CascadeStep:
    def __init__(self, setup):
        self.gains = setup.law_gains("cascade_step", DEFAULTS)
        for key, value in self.gains.items():
            if not isinstance(value, (int, float)) or not 0.0 <= value <= 1000.0:
                raise ValueError(f"[controller.laws.cascade_step]: {key} = {value!r}: a number in [0, 1000]")
        v = setup.vehicle
        self.mass, self.g = v["mass"], v["gravity"]
        self.inertia = (v["inertia_x"], v["inertia_y"], v["inertia_z"])

    def step(self, tick):
        k = self.gains
        x, y, z = tick.measured.position
        vx, vy, vz = tick.measured.velocity
        phi, theta, psi = tick.measured.attitude
        rates = tick.measured.attitude_rate
        r = tick.reference
        (xr, yr, zr), (vxr, vyr, vzr), (axr, ayr, azr) = r.position, r.velocity, r.acceleration
        psi_r, psi_rate_r, _ = r.yaw
        # The position loop: the accelerations wanted, then the tilt that gives them at yaw psi.
        ax = axr + k["position_kp"] * (xr - x) + k["position_kd"] * (vxr - vx)
        ay = ayr + k["position_kp"] * (yr - y) + k["position_kd"] * (vyr - vy)
        az = azr + k["z_kp"] * (zr - z) + k["z_kd"] * (vzr - vz)
        limit = k["max_tilt"]
        phi_r = max(-limit, min(limit, (ax * math.sin(psi) - ay * math.cos(psi)) / self.g))
        theta_r = max(-limit, min(limit, (ax * math.cos(psi) + ay * math.sin(psi)) / self.g))
        # The attitude loop, and the wrench on the vehicle's own mass and inertia.
        errors = (phi_r - phi, theta_r - theta, psi_r - psi)
        error_rates = (-rates[0], -rates[1], psi_rate_r - rates[2])
        torques = [
            self.inertia[i] * (k["attitude_kp"] * errors[i] + k["attitude_kd"] * error_rates[i]) for i in range(3)
        ]
        thrust = self.mass * (self.g + az) / (math.cos(phi) * math.cos(theta))
        return tick.thrusts_for((thrust, *torques))


if __name__ == "__main__":
    kestrel.fly_step(CascadeStep)
