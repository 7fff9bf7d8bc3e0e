# A cell built today from the same parts: both cameras hardware-triggered together, a bright light
# that allows a 0.5 ms exposure (motion blur of a part still moving at 10 mm/s: 5 um, a sixth of a
# pixel, so no wait for the arm to settle before an exposure), the same UR arm. Device data only.
profile: modern
backend:
  time_model:
    trigger: hardware
    command_latency_s: 0.006        # RTDE round trip, 2-3 cycles of 2 ms (measured on a UR10e)
    settle_s: 0.005
    capture_settle_s: 0.0
    camera:
      exposure_s: 0.0005
      line_time_s: 13.9e-6          # Sony IMX264 at 35 frames/s
      bytes_per_pixel: 1.0
      link_bytes_per_s: 380.0e+6    # USB 3.0, one link per camera
      trigger_latency_s: 0.0005
  arm:
    repeatability_mm: 0.03          # UR5e, ISO 9283
    reported_pose_std_mm: 0.002
  sensor:
    enabled: true
    full_well_e: 10500.0            # Sony IMX264 (EMVA 1288 data of the Basler acA2440-35um)
    read_noise_e: 2.4
    gain_db: 0.0
