"""A simulated autopilot and its acceptance checker, for the demo, the tests and the benches.

Never imported by the product (``heightfuse run``, ``replay``, the library API).
``scenario`` picks a :mod:`fusion.sim` flight and the faults to inject; ``autopilot``
streams it as a PX4 or ArduPilot would, over UDP on 127.0.0.1, and checks what comes back
with ``acceptance`` (a mirror of the autopilots' rules); ``messages`` is the one encoder of
a simulated vehicle's samples as MAVLink, shared with ``synthetic`` (offline tlogs with
faults); ``can_node`` is a simulated DroneCAN ground barometer; ``cli`` the simulator's
command line (``python -m companion.simulated serve``); ``loopback`` a free UDP port.
"""
