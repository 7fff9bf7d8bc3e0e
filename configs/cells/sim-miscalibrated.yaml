# The fixture of sim.yaml with its cameras much further from their nominal poses (hidden errors of
# 5 mm and 1 degree standard deviation instead of 1 mm and 0.2 degree): a cell to try
# `cell calibrate` on. Its servo crops, cut with the nominal calibration, miss the hole.
extends: sim.yaml
name: sim-fixture-miscalibrated
backend:
  uncertainty:
    camera_position_std_mm: 5.0
    camera_rotation_std_deg: 1.0
