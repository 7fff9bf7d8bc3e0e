# The paper's cell: two table-mounted cameras with long exposures, each on its own USB 3.0 link and
# triggered by its own software command, a UR arm driven with blocking linear moves. The paper
# captured the two cameras one after the other (and says capturing them in parallel would save
# time); this cell captures them together unless the cell config says `camera_capture:
# one_after_another`. The paper publishes no exposure time and no settling time; those two (marked
# "fitted") are taken from its own measured split of a servoed insertion (capture 0.5 s for 3
# iterations of 2 sequential captures; robot motion 0.4 s for 3 moves).
# Everything else is device data (see sim/config.py for the devices).
profile: paper-2023
backend:
  time_model:
    trigger: software
    command_latency_s: 0.006        # RTDE round trip, 2-3 cycles of 2 ms (measured on a UR10e)
    settle_s: 0.005
    capture_settle_s: 0.096         # fitted: (0.4 s - 3 moves of ~0.037 s) / 3, the arm at rest before each exposure
    camera:
      exposure_s: 0.078             # fitted: 0.5 s / 6 captures, less readout, transfer and trigger
      line_time_s: 13.9e-6          # Sony IMX264 at 35 frames/s
      bytes_per_pixel: 1.0
      link_bytes_per_s: 380.0e+6    # USB 3.0
      trigger_latency_s: 0.0005
  arm:
    repeatability_mm: 0.03          # UR5e, ISO 9283
    reported_pose_std_mm: 0.002
  sensor:
    enabled: true
    full_well_e: 10500.0            # Sony IMX264 (EMVA 1288 data of the Basler acA2440-35um)
    read_noise_e: 2.4
    gain_db: 0.0
