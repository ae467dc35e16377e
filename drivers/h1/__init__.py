"""Unitree H1 over zenoh (zenoh-bridge-dds): CDR codec, wireless remote, driver."""
