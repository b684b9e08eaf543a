"""heightfuse.companion — the I/O side: MAVLink, CAN, CLI, replay and the live companion."""
