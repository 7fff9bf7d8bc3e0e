name: boxheader-2x5
description: 2 x 5 shrouded box header (IDC), 0.64 mm square pins at 2.54 mm
body: {shape: box, size_mm: [20.3, 8.85, 8.9], color: [0.12, 0.12, 0.13]}
pins:
  - {position_mm: [-5.08, -1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [-2.54, -1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [0.0, -1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [2.54, -1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [5.08, -1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [-5.08, 1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [-2.54, 1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [0.0, 1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [2.54, 1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
  - {position_mm: [5.08, 1.27], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.02, pad_diameter_mm: 1.7}
feeder: {pick_position_mm: [300.0, 150.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [-15.0, -24.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 7.0, max_correction_mm: 2.0, crop_pin: 0}  # a corner pin: a row's middle looks the same a pitch off
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.15}
