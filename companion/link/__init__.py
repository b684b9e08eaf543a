"""The MAVLink session with the autopilot: identity on the link, streams, TIMESYNC, STATUSTEXT.

``session`` is the :class:`Link` itself (liveness, who is who, reboots); ``streams`` the
stream requests and the measured rates; ``timesync`` the TIMESYNC exchange; ``statustext``
the paced queue of what the companion says.
"""

from companion.link.session import Link

__all__ = ["Link"]
