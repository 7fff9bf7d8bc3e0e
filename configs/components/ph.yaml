name: ph
description: 1x6 pin header, 2.54 mm pitch, 0.64 mm square pins
body: {shape: box, size_mm: [15.24, 2.54, 2.5], color: [0.05, 0.05, 0.05]}
pins:
  - {position_mm: [-6.35, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [-3.81, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [-1.27, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [1.27, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [3.81, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
  - {position_mm: [6.35, 0.0], shape: square, size_mm: 0.64, length_mm: 3.0, hole_diameter_mm: 1.4, pad_diameter_mm: 2.0}
feeder: {pick_position_mm: [250.0, 100.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [-25.0, 15.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 6.0, max_correction_mm: 2.0, crop_pin: 5}  # the row's end: a view of its middle looks the same half a pitch either way
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.12}
