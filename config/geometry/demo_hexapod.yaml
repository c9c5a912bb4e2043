# Demo 6-6 Gough-Stewart platform (fpm_guard's default geometry).
# Semi-regular hexagons: base radius 0.25 m, joints at 120 deg +- 10 deg;
# platform radius 0.15 m, joints at 60 deg + 120 deg k +- 10 deg.  Leg i
# joins base_points[i] to platform_points[i] (the usual zig-zag).
name: demo-hexapod
units: m
base_points:          # B_i in the base frame
  - [0.246202, -0.043412, 0.000000]
  - [0.246202, 0.043412, 0.000000]
  - [-0.085505, 0.234923, 0.000000]
  - [-0.160697, 0.191511, 0.000000]
  - [-0.160697, -0.191511, 0.000000]
  - [-0.085505, -0.234923, 0.000000]
platform_points:      # a_i in the platform frame
  - [0.096418, -0.114907, 0.000000]
  - [0.096418, 0.114907, 0.000000]
  - [0.051303, 0.140954, 0.000000]
  - [-0.147721, 0.026047, 0.000000]
  - [-0.147721, -0.026047, 0.000000]
  - [0.051303, -0.140954, 0.000000]
home:                 # mid-stroke, platform parallel to the base
  position: [0.0, 0.0, 0.30]
  orientation: [0.0, 0.0, 0.0, 1.0]
characteristic_length: 0.15   # platform radius, metres

# Admissible motion (docs/limits.md).  Actuator stroke 0.26-0.50 m (home
# 0.343 m); spherical joints with 60 deg cones about the base's +z and the
# platform's -z (home 29 deg, 50.6 deg at the Fichter twist of 90 deg at
# z = 0.3); the platform origin in a box about home.  No rotation or step
# limit: the demo twists about z past 90 deg to reach the singularity.
limits:
  leg_length: [0.26, 0.50]
  base_joint_angle: 60
  platform_joint_angle: 60
  position: {min: [-0.12, -0.12, 0.22], max: [0.12, 0.12, 0.42]}
