name: dsub
description: DE-9 male D-sub, PCB mount, two rows (5 + 4) of 0.8 mm solder pins
body: {shape: box, size_mm: [30.8, 12.5, 12.0], color: [0.62, 0.62, 0.64]}
pins:
  - {position_mm: [-5.54, 1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [-2.77, 1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [0.0, 1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [2.77, 1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [5.54, 1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [-4.155, -1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [-1.385, -1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [1.385, -1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [4.155, -1.42], shape: round, size_mm: 0.8, length_mm: 3.5, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
feeder: {pick_position_mm: [250.0, -50.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [-15.0, -12.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 7.0, max_correction_mm: 2.0, crop_pin: 8}  # both rows and the end: a view of the middle looks the same half a pitch or a row off
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.15}
