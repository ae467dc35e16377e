"""Perception beside the control loop: Livox Mid-360 (SDK2) driver and simulation, KISS-ICP
odometry with an IMU position filter, a gravity-aligned robot-centred elevation map, and the
policy's 96 heights (`pipeline.PerceptionPipeline.sample()`, the loop's height source)."""
