# A real cell: UR e-series arm (ur_rtde), Robotiq 2F gripper (URCap socket), two table-mounted
# cameras (OpenCV). Units: mm, degrees, seconds; the cell frame is the robot's base frame.
# Replace the camera calibration with your own (docs/real-cell.md).
extends: [arms/ur5e.yaml]
name: ur-cell
cameras:
  - name: cam_left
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
gripper_clearance_mm: 4.0            # the fingers open 4 mm beyond the part's body, with backend.gripper.width_map
reject_position_mm: [300.0, -150.0, 80.0]
backend:
  type: ur
  robot:
    host: 127.0.0.1            # the controller's address (127.0.0.1: the loopback test controller)
    connect_timeout_s: 5.0
    probe_speed_mm_s: 10.0     # guarded descent of each insertion attempt
    probe_acceleration_mm_s2: 500.0
    max_force_n: 25.0          # stop and fail above this, whatever a recipe asks
    command_timeout_s: 30.0
    stale_data_s: 0.5
  gripper:
    port: 63352                # Robotiq URCap socket server on the controller
    speed: 255
    force: 100
    # width_map: [[0, 85.0], [227, 0.0]]   # [position, width_mm] twice, measured on your gripper: without it the
    #                                        fingers open fully (open_position) whatever gripper_clearance_mm says
  cameras:                     # a device index (0), a device (/dev/video0), a video file or URL, or images
    cam_left: {source: ur-frames/cam_left-*.png}     # replayed stills for a dry run: use your cameras
    cam_right: {source: ur-frames/cam_right-*.png}
  travel_limits:
    margin_mm: 2.0             # beyond servo.max_correction_mm + spiral.search_radius_mm around each hole
    feeder_radius_mm: 5.0
