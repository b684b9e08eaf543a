"""MAVLink transports behind one small interface (:class:`companion.backends.base.Backend`)."""
