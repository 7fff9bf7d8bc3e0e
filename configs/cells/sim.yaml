# The simulated two-camera PCB fixture (the default cell), on the paper's hardware: the latencies
# and noise of configs/cells/profiles/paper.yaml (sim-modern.yaml: the same fixture, a modern cell),
# in a world at its published tolerances (configs/cells/tolerances/published.yaml; ideal.yaml and
# 2x.yaml beside it). Units: mm, degrees, seconds.
extends: [arms/ur5e.yaml, profiles/paper.yaml, tolerances/published.yaml]
name: sim-fixture
cameras:
  - name: cam_left
    # 5 MP sensor (3.45 um pixels) with a 25 mm-class lens (fx 8000 px: 27.6 mm), 250 mm away and 25 degrees above the board (low enough
    # to see the pins under a part's body): ~32 px/mm. Read out as 320 px windows.
    intrinsics: {width: 2448, height: 2048, fx: 8000.0, fy: 8000.0, cx: 1224.0, cy: 1024.0}
    extrinsics:
      position_mm: [270.041, -185.601, 125.655]
      quaternion_wxyz: [0.512432, -0.804357, 0.253613, -0.161569]
    window_px: 320
  - name: cam_right
    intrinsics: {width: 2448, height: 2048, fx: 8000.0, fy: 8000.0, cx: 1224.0, cy: 1024.0}
    extrinsics:
      position_mm: [529.959, -185.601, 125.655]
      quaternion_wxyz: [0.512432, -0.804357, -0.253613, 0.161569]
    window_px: 320
board:
  position_mm: [400.0, 0.0, 20.0]   # top surface centre of the PCB in the fixture
  yaw_deg: 0.0
  size_mm: [80.0, 60.0, 1.6]        # outline (board x, board y) and thickness
workspace:                           # where the TCP may ever be (cell frame); every target is checked
  min_mm: [150.0, -160.0, 15.0]      # the fixture's table and guarding leave this box free; the cameras (y -186) lie outside it
  max_mm: [650.0, 250.0, 400.0]
  robot_base_mm: [0.0, 0.0, 0.0]     # the cell frame is the robot's base frame
  reach_mm: 850.0                    # UR5e
  max_insertion_tilt_deg: 10.0
safe_height_mm: 30.0
gripper_clearance_mm: 4.0            # estimate: the fingers open 4 mm beyond the part's body (2 mm a side)
reject_position_mm: [300.0, -150.0, 80.0]
backend:
  type: sim
  cell_seed: 0            # the simulated cell's own camera miscalibration (constant across runs)
  as_built_cameras:       # where the cameras were built to sit: `cameras` above, kept here for a calibrated config
    cam_left: {position_mm: [270.041, -185.601, 125.655], quaternion_wxyz: [0.512432, -0.804357, 0.253613, -0.161569]}
    cam_right: {position_mm: [529.959, -185.601, 125.655], quaternion_wxyz: [0.512432, -0.804357, -0.253613, 0.161569]}
  shader: minimal
  board_recipes:
    - ../components/ph.yaml
    - ../components/led.yaml
    - ../components/c1.yaml
    - ../components/dsub.yaml
    - ../components/c2.yaml
  time_model:                # the profile's latencies, and these
    probe_speed_mm_s: 30.0
    probe_acceleration_mm_s2: 1500.0
    contact_detect_s: 0.02
    gripper_s: 0.3
    charge_compute_time: true
  lighting:
    ambient_range: [0.25, 0.45]
    key_light_range: [0.8, 1.6]
    color_jitter: 0.05
