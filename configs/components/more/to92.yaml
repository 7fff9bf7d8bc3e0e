name: to92
description: TO-92 transistor, three 0.45 mm leads in line at 1.27 mm (its D-shaped body as the box around it)
body: {shape: box, size_mm: [4.8, 3.8, 4.8], color: [0.06, 0.06, 0.07]}
pins:
  - {position_mm: [-1.27, 0.0], shape: round, size_mm: 0.45, length_mm: 12.7, hole_diameter_mm: 0.8, pad_diameter_mm: 1.1}
  - {position_mm: [0.0, 0.0], shape: round, size_mm: 0.45, length_mm: 12.7, hole_diameter_mm: 0.8, pad_diameter_mm: 1.1}
  - {position_mm: [1.27, 0.0], shape: round, size_mm: 0.45, length_mm: 12.7, hole_diameter_mm: 0.8, pad_diameter_mm: 1.1}
feeder: {pick_position_mm: [300.0, -150.0, 30.0], yaw_deg: 0.0}
target: {board_position_mm: [30.0, 2.0], board_rotation_deg: 0.0, insertion_direction: [0.0, 0.0, -1.0]}
# A stub may load one lead alone. Its Euler load (fixed in the body, free at the tip: pi^2 E I / (2 L)^2) for a
# 0.45 mm round lead 12.7 mm long (JEDEC TO-92's minimum length) is 6.2 N in steel (200 GPa): the cell's default
# 5 N threshold plus 10 N margin buckles it at the first stub, and every search after is futile. Threshold
# plus margin stay under it here. In a copper alloy (~110 GPa: 3.4 N) even this buckles, and 3 N is under the
# UR5e's rated force precision (3.5 N, e-Series data sheet): on a real UR5e such a part wants an external
# force sensor, or its leads cut shorter before insertion.
spiral: {tolerance_mm: 0.1, search_radius_mm: 1.5, probe_depth_mm: 1.0, force_threshold_n: 3.0, peak_margin_n: 3.0}
grasp: {max_retries: 2}
servo: {n_iters: 3, crop_size_px: 128, crop_span_mm: 5.0, max_correction_mm: 2.0}
collection: {insertions: 10, samples_per_insertion: 100, max_inplane_offset_mm: 1.0, max_axial_offset_mm: 1.0}
training: {architecture: smallcnn, input_px: 48, weights: none, rmse_threshold_mm: 0.05}
