# Parameters of the fpm_guard node for the bundled demo hexapod.
# Use: ros2 run fpm_guard guard --ros-args --params-file config/guard.yaml
/**:
  ros__parameters:
    # Geometry YAML of the mechanism (read-only); empty = bundled demo hexapod.
    geometry_file: ""
    # Depth of the reliable keep-last pose_cmd / pose_safe queues (read-only):
    # 100 is 0.1 s at 1 kHz, so a burst after a scheduling stall is absorbed
    # rather than dropped (10 lost ~0.15 % at 1 kHz on a 2-core machine).
    qos_depth: 100
    # Margin metric: det_normalized (det J / (prod d_i L^3), unit-free),
    # det_raw (|det J| in geometry units^9) or distance (|N| / |grad N|, m).
    # Each metric has its own bands, so switching the metric alone switches
    # to bands meant for it.
    metric: det_normalized
    det_normalized:
      # Reject poses whose metric is <= reject_band.
      reject_band: 0.02
      # Flag accepted poses whose metric is <= warn_band (>= reject_band).
      warn_band: 0.25
    # det_raw and distance bands default to the same fraction of their value
    # at the geometry's home pose (the home pose gets the same verdict with
    # every metric); set them here to override, e.g. for the demo hexapod:
    # det_raw:
    #   reject_band: 1.1e-07
    #   warn_band: 1.37e-06
    # distance:
    #   reject_band: 0.000537
    #   warn_band: 0.00671
    # Hysteresis: once flagged, stay flagged until metric > warn_band * leave_factor.
    leave_factor: 1.2
    # filter: drop or hold rejected poses; flag_only: republish every pose
    # that could be evaluated, rejected ones too (invalid ones never).
    mode: filter
    # drop; hold: republish the last forwarded pose with the new stamp;
    # clamp (filter mode): forward the farthest pose along the step whose
    # whole sub-segment is admissible (outside the reject band, no crossing,
    # within every limit), less a 1 % margin; none = a hold.
    on_reject: drop
    # Reject steps whose straight segment from the last accepted pose crosses det J = 0.
    check_segment: true
    # Accept poses inside the reject band that move away from the locus.
    allow_escape: true
    # Reject poses in any other frame; empty = accept any frame.
    expected_frame_id: ""
    # Where the segment check of a command starts: commanded (the last
    # forwarded pose) or measured (the pose solved from leg_lengths_measured,
    # sensor_msgs/JointState leg_1 ... leg_6, if fresher than measured_timeout
    # seconds; otherwise commands are rejected: no fresh measured pose).
    reference: commanded
    measured_timeout: 0.5
    # Seconds spent at start certifying the geometry's limited workspace
    # (position box and rotation limit) singularity-free (read-only; 0: skip).
    certify_time_budget: 2.0
    # QoS of pose_cmd / pose_safe may be overridden here, e.g.:
    # qos_overrides:
    #   /pose_cmd:
    #     subscription:
    #       depth: 20
