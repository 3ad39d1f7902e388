"""The rig's Zenoh service: its protocol, the run manager, telemetry, and the clients."""
