# The real cell of ur.yaml with a machine-vision camera through Aravis (GigE Vision or USB3 Vision;
# docs/real-cell.md). As shipped it runs with no hardware: the controller is the loopback test
# controller (ur.yaml's host), cam_left is Aravis's GigE Vision camera emulator on the loopback
# (`arv-fake-gv-camera-0.8 -i 127.0.0.1 -s GV01`, a 2048 x 2048 sensor) and cam_right replays a still.
# For your cell: name each camera's serial (or id, or IP address) under backend.cameras, and put in
# the calibration `cell calibrate` wrote for your cameras.
extends: ur.yaml
name: ur-genicam-cell
cameras:
  - name: cam_left
    intrinsics: {width: 2048, height: 2048, fx: 8000.0, fy: 8000.0, cx: 1024.0, cy: 1024.0}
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
backend:
  cameras: !replace              # not merged with ur.yaml's: a GenICam camera has no `source`
    cam_left: {driver: genicam, device: GV01, pixel_format: Mono8, exposure_us: 5000.0}
    cam_right: {source: ur-frames/cam_right-*.png}   # a second GenICam camera in a real cell
