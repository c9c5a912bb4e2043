# An irregular 6-6 Gough-Stewart platform for the soundness property test
# (test/test_soundness.py): no symmetry in the joint angles, radii or
# heights, a non-planar base and platform, and a home pose that is off
# centre and tilted (12 deg about (0.3, -0.2, 1)), so that Rodrigues
# parameters measured from home differ from those measured from the base
# frame.  At home the legs are 0.36..0.42 m and det J_n = -1.32 (clearly
# non-singular, and negative: the sign convention matters).
name: irregular-hexapod
units: m
base_points:
  - [0.3021, -0.0697, 0.0]
  - [0.2650, 0.0515, 0.012]
  - [-0.0702, 0.2814, -0.008]
  - [-0.2491, 0.2165, 0.020]
  - [-0.1773, -0.1902, 0.0]
  - [-0.0418, -0.2971, -0.015]
platform_points:
  - [0.0955, -0.1024, 0.0]
  - [0.1340, 0.1047, -0.010]
  - [0.0488, 0.1418, 0.006]
  - [-0.1197, 0.0084, 0.0]
  - [-0.1530, -0.0468, 0.012]
  - [0.0670, -0.1114, -0.004]
home:
  position: [0.015, -0.010, 0.340]
  orientation: [0.0295, -0.019666, 0.098332, 0.994522]
characteristic_length: 0.16
