# The world of earlier releases: straight leads of their drawn length, holes 5 um from the drawing at
# their nominal diameter, a grasp that errs only in-plane and never slips, a sharp success test, an arm
# that stops dead, frames stamped with their true exposure, one lamp direction. For comparison only.
tolerances: ideal
backend:
  uncertainty:
    board_translation_std_mm: 0.15
    board_yaw_std_deg: 0.05
    hole_position_std_mm: 0.005
    hole_diameter_std_mm: 0.0
    in_hand_offset_std_mm: 0.15
    in_hand_yaw_std_deg: 0.15
    grasp_tilt_std_deg: 0.0
    grasp_height_std_mm: 0.0
    slip_per_stub_std_mm: 0.0
    camera_position_std_mm: 1.0
    camera_rotation_std_deg: 0.2
    grasp_failure_probability: 0.02
    lead_tip_std_mm: {led: 0.0, c1: 0.0, c2: 0.0, ph: 0.0, dsub: 0.0, default: 0.0}
    lead_length_std_mm: 0.0
    lamp_direction_std_deg: 0.0
    exposure_stamp_std_s: 0.0
    triggered_stamp_std_s: 0.0
    pose_clock_offset_std_s: 0.0
  vibration: {frequency_hz: 10.0, damping_ratio: 0.05, participation: 0.0}
  contact: {chamfer_mm: 0.0, buckling: false}
  optics: {distortion: [0.0, 0.0, 0.0, 0.0, 0.0], f_number: null, shadows: false, board_print: false, silkscreen_registration_std_mm: 0.0}  # a pinhole, a plain board
