name: c2
description: radial electrolytic capacitor, 10 mm x 16 mm, 5.0 mm lead pitch
body: {shape: cylinder, size_mm: [10.0, 10.0, 16.0], color: [0.08, 0.08, 0.1]}
pins:
  - {position_mm: [-2.5, 0.0], shape: round, size_mm: 0.6, length_mm: 4.0, hole_diameter_mm: 0.8, pad_diameter_mm: 1.8}
  - {position_mm: [2.5, 0.0], shape: round, size_mm: 0.6, length_mm: 4.0, hole_diameter_mm: 0.8, pad_diameter_mm: 1.8}
feeder: {pick_position_mm: [250.0, -100.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [20.0, -12.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 7.0, max_correction_mm: 2.0}
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.05}
