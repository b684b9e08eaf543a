"""heightfuse's companion side: from the autopilot's messages to the height sent back.

The folders draw the data flow: ``io`` (transports and log readers) → ``decode`` →
``pipeline`` (identity, clock, stream selection) → :mod:`fusion` → ``output`` (the gate,
encoding, replay outputs) → ``io``; ``link`` is the session with the autopilot, ``apps``
the applications, ``simulated`` the simulated autopilot for demo and tests.
"""
