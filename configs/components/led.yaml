name: led
description: 5 mm through-hole LED, two 0.5 mm leads at 2.54 mm
body: {shape: cylinder, size_mm: [5.0, 5.0, 8.6], color: [0.85, 0.1, 0.08]}
pins:
  - {position_mm: [-1.27, 0.0], shape: round, size_mm: 0.5, length_mm: 5.0, hole_diameter_mm: 0.7, pad_diameter_mm: 1.6}
  - {position_mm: [1.27, 0.0], shape: round, size_mm: 0.5, length_mm: 5.0, hole_diameter_mm: 0.7, pad_diameter_mm: 1.6}
feeder: {pick_position_mm: [250.0, 50.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [0.0, 18.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 5.0, max_correction_mm: 2.0}
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.05}
