"""The `camera` service: a real vehicle's camera (video file, V4L2 device, stream) or a SITL
render on the simulator's camera keys, so the vision front end runs unchanged (service.py;
calibration.py reads calibration files, sources.py opens and converts the frames)."""
