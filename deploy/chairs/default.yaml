# yaml-language-server: $schema=../../docs/schemas/chair.schema.json
# Default chair profile: a typical rear-wheel-drive powered wheelchair.
# Body frame: origin f1 at the centre of the drive axle, x forward, y left, z up (metres).
name: rwd-standard
drive:
  track: 0.54            # W, distance between the drive wheels (eqs 3-4)
  max_speed: 1.2         # v_max at full joystick, m/s
  max_turn: 1.6          # w_max at full joystick, rad/s
  accel: 1.0             # m/s^2, per wheel
  decel: 2.0             # m/s^2, per wheel, also the watchdog's stop ramp
  motor_lag: 0.08        # s, first-order lag of each drive motor
  mass: 150.0            # kg, chair and user
# One entry per DLAFF layer, lowest first. z bands must not overlap.
# a: half length of the inner ellipse; l: its forward reach r(0) (a <= l < 2a, eq 9);
# friction: speed_coeff = 1/friction (eq 11); x: turn_coeff = speed_coeff/x (eq 18),
# at least 10*speed_coeff/((a-b)+speed_coeff) (eq 19); k_f: steepness of eq 5.
# footprint: the chair's outline in this band (body frame polygons), for the sim and
# for clearance. Each inner ellipse contains its footprint ahead of the axle with about
# 5 cm to spare (F = 1 only on the ellipse, so a chair creeping under a force just below 1
# must not touch before it), and b < 0.40 passes a 0.80 m doorway. Behind the axle the
# base's corners stand outside it, as on the paper's chair: that is where its assisted
# collisions happened.
layers:
  - name: legs
    z: [0.0, 0.45]
    a: 0.53
    l: 0.90
    friction: 10.0
    x: 5.0
    k_f: 0.12
    footprint:
      - [[-0.20, -0.31], [0.55, -0.31], [0.55, 0.31], [-0.20, 0.31]]   # base and drive wheels
      - [[0.55, -0.25], [0.80, -0.15], [0.84, -0.06], [0.84, 0.06], [0.80, 0.15], [0.55, 0.25]]  # footrests and feet
  - name: body
    z: [0.45, 1.0]
    a: 0.44
    l: 0.65
    friction: 10.0
    x: 7.0
    k_f: 0.12
    footprint:
      - [[-0.20, -0.31], [0.35, -0.31], [0.35, 0.31], [-0.20, 0.31]]   # seat and armrests
      - [[0.35, -0.22], [0.52, -0.22], [0.52, 0.22], [0.35, 0.22]]     # thighs and knees
  - name: head
    z: [1.0, 1.5]
    a: 0.25
    l: 0.30
    friction: 10.0
    x: 10.0
    k_f: 0.10
    footprint:
      - [[-0.14, -0.10], [-0.08, -0.19], [0.10, -0.21], [0.18, -0.15], [0.22, -0.08], [0.22, 0.08], [0.18, 0.15], [0.10, 0.21], [-0.08, 0.19], [-0.14, 0.10]]  # head and upper torso
# The chair is in its sensors' view (shared/body.py): the sim renders every layer's
# footprint over its band and each camera's mast into every frame, and perception drops
# the returns on them. `forcefield coverage` shows what is left of each layer's view.
sensors:
  # One depth camera (a mapping, published on sensors/depth), or a list of them (the first
  # on sensors/depth, camera <name> after it on sensors/depth/<name>): wide-view.yaml.
  depth:
    name: depth            # topics and frame id (depth_optical)
    width: 640
    height: 480
    hfov_deg: 57.0
    vfov_deg: 43.0
    range: [0.8, 4.0]
    rate_hz: 30.0
    # 1.80 m up so that the floor shows over the user's head from about 1.4 to 3.2 m ahead,
    # where drop edges (kerbs) are found; at 1.65 m the head hid every floor return within
    # the 4 m range, and no drop could be seen.
    mount: {xyz: [-0.25, 0.0, 1.80], rpy_deg: [0.0, 30.0, 0.0]}   # behind and above the head, pitched down
    mast: {radius: 0.02, z: [0.45, 1.77]}                         # the pole under it, from the seat back
    noise: {sigma_at_1m: 0.0015, dropout: 0.01}                   # sigma grows with range squared
  lidar:
    fov_deg: 270.0
    step_deg: 0.5
    range: [0.08, 10.0]
    rate_hz: 20.0
    mount: {xyz: [0.62, 0.0, 0.25], rpy_deg: [0.0, 0.0, 0.0]}
    noise: {sigma: 0.01, dropout: 0.0}
# The sim's wheel encoders, what motor/state reads (docs/odometry.md); all 0 = exact.
# sim/truth and the scoring stay exact whatever these are.
odometry:
  scale_sigma: 0.003     # each wheel's radius error, fraction (1 sigma), drawn once per run
  noise_sigma: 0.02      # wheel-speed noise, fraction of the wheel's speed (1 sigma)
  noise_tau: 0.2         # s, its correlation time
  slip: 0.5              # part of the motor's speed beyond the chair's motion the encoder reads
perception:
  bins: 180              # polar bins over 360 degrees around f1
  floor_clearance: 0.05  # points lower than this above the floor plane are floor
  max_range: 6.0         # points further than this from f1 are ignored
  drop_threshold: 0.04   # floor more than this below z=0 counts as a drop
  despeckle: 3           # median filter aperture on the depth image (0 = off)
  downsample: 2          # keep every n-th pixel in each direction after filtering
