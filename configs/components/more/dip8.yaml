name: dip8
description: 8-pin plastic DIP (300 mil), leads at 2.54 mm in two rows 7.62 mm apart, leaving the body at its long sides
body: {shape: box, size_mm: [9.4, 6.35, 3.3], color: [0.08, 0.08, 0.09], grip_axis: x}  # held at its ends: the leads leave the long sides
pins:  # JEDEC MS-001: rows 7.62 mm apart, 2.54 mm pitch, 3.3 mm below the seating plane; the 0.46 x 0.25 mm lead as its 0.5 mm envelope
  - {position_mm: [-3.81, -3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [-1.27, -3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [1.27, -3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [3.81, -3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [-3.81, 3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [-1.27, 3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [1.27, 3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
  - {position_mm: [3.81, 3.81], shape: round, size_mm: 0.5, length_mm: 3.3, hole_diameter_mm: 0.8, pad_diameter_mm: 1.6, exit_height_mm: 1.5}
feeder: {pick_position_mm: [250.0, 150.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [0.0, -2.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 5.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 5.0, max_correction_mm: 2.0, crop_pin: 0}  # an end pin: the middle of a row looks the same a pitch off
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.05}
