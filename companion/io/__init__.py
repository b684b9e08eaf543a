"""Where data enters and leaves: transports to the autopilot and readers of recorded logs.

Transports (:mod:`companion.io.transport` and its implementations) move MAVLink messages
over pymavlink or MAVSDK, or read a ground barometer on a CAN bus; readers turn a log file
into the same message objects with the log's own clock (tlog, DataFlash). Nothing here
knows what a height is: :mod:`companion.decode` turns what arrives into samples.
"""
