# yaml-language-server: $schema=../../docs/schemas/devices.schema.json
# Devices of the chair's computer, read by `forcefield sensors --config` (deploy/stacks/chair.yaml).
# The /dev/forcefield-* names are stable links made by the udev rules in docs/hardware.md;
# a USB device keeps its name whichever port it is plugged into and after a replug.
# Where each sensor sits on the chair (the mount pose), its field of view and range are
# the chair profile's (deploy/chairs/*.yaml, sensors:), which perception reads too.
lidar:
  driver: rplidar
  port: /dev/forcefield-lidar
  baud: 115200            # A1, A2M8: 115200; A2M12, A3: 256000
  motor: auto             # DTR (the A1's adapter), plus SET_MOTOR_PWM on an A2/A3; dtr, pwm, none
  pwm: 660                # A2/A3 motor duty, 0..1023
  angle_offset_deg: 0.0   # where the device's 0 deg points, ccw from the laser frame's +x
  step_deg: 1.0           # published beams: the A1's node spacing (about 1 deg at 5.5 Hz);
                          # fov_deg (default: the chair profile's, 270) crops the full turn
  # range: [0.15, 12.0]   # published range_min/max (default: the chair profile's)
# depth: one device, or a list of them for a chair profile with several cameras
# (deploy/chairs/wide-view.yaml): one entry per camera, in the profile's order or named
# with `camera: <name>`; each publishes on its camera's topics (docs/perception.md).
depth:
  driver: v4l2            # v4l2 (OpenCV), realsense (needs pyrealsense2), file (recorded frames)
  device: /dev/forcefield-depth
  fourcc: "Z16 "          # or "Y16 ": a 16-bit depth stream
  width: 640
  height: 480
  fps: 30
  depth_scale_mm: 1.0     # millimetres per count (RealSense D4xx and most Z16 cameras: 1)
  # intrinsics: {fx: 385.2, fy: 385.2, cx: 320.4, cy: 238.9}  # a calibration at width x height;
  #                         # without it: the chair profile's hfov/vfov
