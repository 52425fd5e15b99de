"""Kestrel for a control law written in Python.

A Python program that ends with ``kestrel.fly(MyLaw)`` is a controller process of a Kestrel
flight: ``kestrel fly --controller-exec venv/bin/python --controller-arg my_law.py`` flies it, as
the active controller, a shadow that takes over (``kestrel swap --exec``) or the standby
(``--standby-exec``). The protocol -- the flags the supervisor passes, the setup file, placement
and priority, ready, warm-up, following and taking over, retirement, the final report -- runs in
Kestrel's runtime (the native module ``kestrel._kestrel``); Python is called only for the law.

Two forms:

- ``fly(factory)``: the law alone. ``factory(setup)`` returns an object with
  ``vertical_feedback(z) -> float`` and ``wrench(law) -> (U1, U2, U3, U4)``, and optionally
  ``follow(applied)``; Kestrel's controller runs the reference, the x/y outer loop, the attitude
  command filters, the mixer and the clamp around it, and the handoff state on a swap.
- ``fly_step(factory)``: the whole step. ``factory(setup)`` returns an object with
  ``step(tick) -> (T1, T2, T3, T4)``; ``tick`` carries the sensors, the estimate, Kestrel's
  reference and ``tick.thrusts_for(wrench)``, Kestrel's mixer and clamp.

Either object may have ``retune(gains)``: when ``kestrel set`` changes the flight's gains, it is
called before the step of the change's tick with the ``[controller]`` section as it now stands
(a dict shaped as ``setup.gains``; a law's own table under ``gains["laws"]``). An object without
it keeps the gains it was built with.

A law that raises ends its process: the supervisor fails over to the standby if there is one,
and the traceback's last lines are in the flight's report.
"""

import gc
import json
import os
import sys

from ._kestrel import STEP_FAILED, ChannelError, LawInput, Reference, State, Tick
from ._kestrel import fly_law as _fly_law
from ._kestrel import fly_step as _fly_step

__all__ = ["ChannelError", "LawInput", "Reference", "STEP_FAILED", "Setup", "State", "Tick", "fly", "fly_step"]


class Setup:
    """What the supervisor tells a controller to build (Kestrel's controller setup file).

    ``law`` is the law the flight asked for (a law of one's own may ignore it); ``dt`` the control
    period, s; ``vehicle`` the nominal vehicle's parameters (mass, gravity, inertia_x, ...);
    ``gains`` the flight's ``[controller]`` section (``gains["pd"]["kp"]``, ...); ``reference``
    and ``nominal`` as the file holds them; ``arguments`` the program's own command-line
    arguments (those before the protocol's flags).
    """

    def __init__(self, text, arguments):
        setup = json.loads(text)
        self.law = setup["law"]
        self.dt = setup["dt"]
        self.reference = setup["reference"]
        self.nominal = setup["nominal"]
        self.vehicle = setup["nominal"]["params"]
        self.gains = setup["gains"]
        self.arguments = list(arguments)

    def law_gains(self, table, defaults):
        """The gains of a law of one's own: its table ``[controller.laws.TABLE]`` of the flight's
        configuration over ``defaults`` (a dict). A key that ``defaults`` lacks is refused,
        naming the keys allowed."""
        given = self.gains.get("laws", {}).get(table, {})
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise ValueError(
                f"[controller.laws.{table}]: unknown key {unknown[0]!r}; allowed: {', '.join(sorted(defaults))}"
            )
        return {**defaults, **given}


def _program(name):
    return name or os.path.basename(sys.argv[0]) or "python controller"


def _keep_stdout_for_the_protocol():
    # The process's stdout is the supervisor's protocol channel (the runtime writes its role
    # lines there itself): what the law prints from now on goes to stderr, which the supervisor
    # shows, and cannot be taken for a role line.
    sys.stdout.flush()
    sys.stdout = sys.stderr


def _builder(factory):
    def build(text, arguments):
        built = factory(Setup(text, arguments))
        # What the law built is long-lived: out of the collector's sight, so that a collection
        # during the flight scans only what the ticks allocate (docs/benchmarks: gc.freeze).
        gc.collect()
        gc.freeze()
        return built

    return build


def fly(factory, *, program=None, arguments=None):
    """Fly the law ``factory(setup)`` returns, inside Kestrel's controller pipeline, as the
    controller generation the protocol's flags in ``arguments`` (default ``sys.argv[1:]``) name;
    exit with the process's exit code (0 at the flight's end, 2 if it could not start, 3 if the
    law raised)."""
    name = _program(program)
    _keep_stdout_for_the_protocol()
    sys.exit(_fly_law(name, list(sys.argv[1:] if arguments is None else arguments), _builder(factory)))


def fly_step(factory, *, program=None, arguments=None):
    """Fly ``factory(setup).step(tick)``, the whole step in Python, as :func:`fly` flies a law."""
    name = _program(program)
    _keep_stdout_for_the_protocol()
    sys.exit(_fly_step(name, list(sys.argv[1:] if arguments is None else arguments), _builder(factory)))
