"""Fourier GR-1: the parallel-ankle mapping, the actuator wire protocols (FSA fast binary over
UDP, MIT-mode CAN), their transports, the driver over them (driver.py: make_fsa_driver,
make_can_driver) and the wire faces pimd-emulate serves them with (fsa_face, can_face)."""
