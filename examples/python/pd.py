"""Kestrel's PD law (docs/model.md §13) in Python, inside Kestrel's controller pipeline.

The arithmetic is the Rust law's, operation for operation, so a flight with it is bit for bit a
``kestrel fly --controller pd`` flight:

    python3 -m venv v && v/bin/pip install ./python
    kestrel fly --mode lockstep --controller-exec v/bin/python --controller-arg examples/python/pd.py --seed 1 --duration 10
    kestrel fly --mode lockstep --controller pd --seed 1 --duration 10      # the same truth digest
"""

import math

import kestrel


class PD:
    """U1 = M / (cos phi cos theta) (g + kp e + kd edot); U2..U4 = I (kp e + kd edot)."""

    def __init__(self, setup):
        self.kp = setup.gains["pd"]["kp"]
        self.kd = setup.gains["pd"]["kd"]
        vehicle = setup.vehicle
        self.mass, self.gravity = vehicle["mass"], vehicle["gravity"]
        self.inertia = (vehicle["inertia_x"], vehicle["inertia_y"], vehicle["inertia_z"])

    def retune(self, gains):
        """The flight's gains changed in flight (``kestrel set``): the PD's, as the Rust law takes them."""
        self.kp = gains["pd"]["kp"]
        self.kd = gains["pd"]["kd"]

    def feedback(self, channel, e):
        return self.kp[channel] * e.error + self.kd[channel] * e.error_rate

    def vertical_feedback(self, z):
        """The z law's feedback acceleration, for the outer loop (docs/model.md §11)."""
        return self.feedback(0, z)

    def wrench(self, law):
        phi, theta, _ = law.measured.attitude
        tilt = math.cos(phi) * math.cos(theta)
        z, roll, pitch, yaw = law.errors
        return (
            self.mass / tilt * (self.gravity + self.feedback(0, z)),
            self.inertia[0] * self.feedback(1, roll),
            self.inertia[1] * self.feedback(2, pitch),
            self.inertia[2] * self.feedback(3, yaw),
        )


if __name__ == "__main__":
    kestrel.fly(PD)
