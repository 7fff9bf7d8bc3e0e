name: c1
description: radial electrolytic capacitor, 5 mm x 11 mm, 2.0 mm lead pitch
body: {shape: cylinder, size_mm: [5.0, 5.0, 11.0], color: [0.1, 0.16, 0.45]}
pins:
  - {position_mm: [-1.0, 0.0], shape: round, size_mm: 0.5, length_mm: 4.0, hole_diameter_mm: 0.7, pad_diameter_mm: 1.4}
  - {position_mm: [1.0, 0.0], shape: round, size_mm: 0.5, length_mm: 4.0, hole_diameter_mm: 0.7, pad_diameter_mm: 1.4}
feeder: {pick_position_mm: [250.0, 0.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [22.0, 15.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 5.0, max_correction_mm: 2.0}
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.05}
