# A UR5e's motion as the cell plans it (the sim charges the same). Units: mm, rad, seconds.
motion:
  speed_mm_s: 250.0                  # linear moves: URScript movel's defaults (0.25 m/s, 1.2 m/s^2)
  acceleration_mm_s2: 1200.0         # a line that takes over a moving arm (continuous servoing's fast moves)
  linear_acceleration: joint_limits  # every other line from rest: at the most the joint accelerations below allow along it
  fine_speed_mm_s: 50.0              # in-plane moves near the board (spiral, servo)
  fine_acceleration_mm_s2: 800.0
  fine_zone_mm: 3.0                  # descents to a feeder or a hole: at the speed above until 3 mm from the end
  blend_radius_mm: 10.0              # lift, transit and retract blend into the next move 10 mm before their end
  transit: joint                     # feeder, board and reject bin joined by moveJ, through the UR5e's kinematics
  joint_speed_rad_s: 3.14159         # UR5e user manual, technical specifications: 180 deg/s, every joint
  # UR publishes torque, not acceleration, limits. Estimate: what each joint's brakes achieve at full extension
  # with 5 kg (UR5 CB3 manual, stop category 0: from 183 deg/s, base 0.31 rad in 244 ms, shoulder 0.70 rad in
  # 530 ms, elbow 0.22 rad in 164 ms: 13, 6.0 and 19.5 rad/s^2); the wrists take the elbow's. A 1 kg tool
  # within 0.45 m of the base asks less torque for the same acceleration.
  joint_acceleration_rad_s2: [13.0, 6.0, 19.5, 19.5, 19.5, 19.5]
  tcp_speed_mm_s: 1000.0             # UR5e technical specifications: typical TCP speed 1 m/s
  tool_length_mm: 170.0              # estimate: a Robotiq 2F-85 and its coupling, flange to the fingertips' centre
  pose_clock_uncertainty_s: 0.00058  # RTDE at 500 Hz: a pose's instant known to within one 2 ms cycle (uniform, sigma 0.58 ms)
