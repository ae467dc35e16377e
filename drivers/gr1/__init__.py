"""Fourier GR-1: the parallel-ankle mapping and the actuator wire protocols (FSA fast binary
over UDP, MIT-mode CAN) that the GR-1 driver is built from."""
