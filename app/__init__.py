"""The trimule-vision application: simulated station, input devices and teleop, the measurement
workflow and experiments, the viser UI, and the `trimule` command (`app.cli`)."""
