# The world at its published tolerances: every figure from a cited source, or a stated estimate where
# none was found (marked "estimate", with the reasoning). A tolerance given as +-T is taken as 3 standard
# deviations (a capable process). Per lead figures are per lead and per in-plane axis. Units: mm, degrees,
# seconds, N, GPa. Scaled copies: 2x.yaml; the world of earlier releases: ideal.yaml.
tolerances: published
backend:
  uncertainty:
    # The board in its fixture (tooling pins in the board's tooling holes): not published for this
    # fixture; estimate kept from the ideal world.
    board_translation_std_mm: 0.15
    board_yaw_std_deg: 0.05
    # Drilled-hole position +-0.075 mm ("standard drilling tolerance is +/-0.075mm", Quali Eco Circuits
    # drill-hole FAQ; Stevenage Circuits' standard hole-to-hole +-0.065 mm).
    hole_position_std_mm: 0.025
    # Finished plated-hole diameter +-0.08 mm for holes up to 0.8 mm (PCBCart PCB tolerances, "Plated
    # Thru-hole <=0.8mm +-0.08mm"; Summit Interconnect: plated component holes +-0.003 in = +-0.076 mm).
    hole_diameter_std_mm: 0.027
    # The fingers on the part's body: estimate kept from the ideal world (a moulded body is +-0.25 mm,
    # Kingbright WP7113 drawing: "Tolerance is +-0.25 unless otherwise noted").
    in_hand_offset_std_mm: 0.15
    in_hand_yaw_std_deg: 0.15
    # estimate: a third of that +-0.25 mm body tolerance over an 8.6 mm LED body tilts it by ~0.55 deg
    grasp_tilt_std_deg: 0.5
    grasp_height_std_mm: 0.08        # estimate: the same +-0.25 mm along the body, as 3 sigma
    slip_per_stub_std_mm: 0.002      # estimate: the fingers' pads give a few um in-plane under a stubbed probe
    # Calibration left after `cell calibrate` (measured in the sim: about this; see docs/calibration).
    camera_position_std_mm: 1.0
    camera_rotation_std_deg: 0.2
    grasp_failure_probability: 0.02  # estimate: a misfed part in fifty
    lead_tip_std_mm:
      # 5 mm LED: lead spacing 2.54 +-0.25 mm where the leads leave the package (Kingbright WP7113
      # drawing; Broadcom HLMP 5 mm: +-0.38): spacing sigma 0.083, per lead sigma 0.083/sqrt(2)
      led: 0.06
      # radial electrolytics, taped: lead spacing F +0.6/-0.2 mm (Vishay Roederstein taping; Nichicon
      # cut leads F +-0.5): half range 0.4 as 3 sigma of the spacing, per lead /sqrt(2)
      c1: 0.09
      c2: 0.09
      # pin header: pitch 2.54 +-0.05 mm (Wuerth WR-PHD and 661 series drawings), per pin /sqrt(2);
      # D-sub PCB pins held in a moulded insert the same way (estimate: no figure found)
      ph: 0.012
      dsub: 0.012
      default: 0.06
    lead_length_std_mm: 0.08         # estimate: cut leads to the general +-0.25 mm of the drawings
    lamp_direction_std_deg: 10.0     # estimate: the room's light and a lamp aimed by hand, board to board
    # A software trigger over USB 3: the exposure starts a command round trip after the host stamps
    # it (estimate: +-1 ms uniform, sigma 0.58 ms); a hardware trigger stamps within microseconds.
    exposure_stamp_std_s: 0.00058
    triggered_stamp_std_s: 1.0e-6    # estimate: an opto-isolated trigger input's latency jitter, about a microsecond
    # RTDE at 500 Hz: the host knows the controller's clock to within one 2 ms cycle (uniform, sigma 0.58 ms)
    pose_clock_offset_std_s: 0.00058
  vibration:
    # No figure we could read was published for the UR5e: Thomsen et al., "Experimental Implementation
    # of Time-varying Input Shaping on UR Robots" (ICINCO 2019, with Universal Robots) describes the
    # residual vibration of UR arms after a move and its configuration dependence without numbers we
    # could take. Estimates: the lowest structural mode of a 5 kg-class cobot at mid reach is of the
    # order of 10 Hz; harmonic-drive arms are lightly damped (2-5 %, take 5 %); a tenth of the rigid
    # body's acceleration step reaches the tool's mode (30 um after a 1.2 m/s^2 stop).
    frequency_hz: 10.0
    damping_ratio: 0.05
    participation: 0.1
  contact:
    chamfer_mm: 0.05                 # estimate: the edge break of a sheared lead's tip
    guide_friction: 0.3              # estimate: tin on plated copper, dry
    lead_modulus_gpa:
      # LEDs: "LEAD FRAME Sn Plating iron Alloy" (Para Light L-517ED); electrolytics: "most ... are iron
      # leads" (Shenmao); steel 200 GPa. Pin headers and D-sub pins: brass or phosphor bronze, ~110 GPa.
      led: 200.0
      c1: 200.0
      c2: 200.0
      ph: 110.0
      dsub: 110.0
      default: 200.0
    stiffness_n_per_mm: 20.0         # estimate: fingertip pads, part and fixture in series at a stubbed lead
    buckling: true
  optics:
    # The lenses: metrology-grade machine-vision lenses hold below 0.1 % distortion (Sirtec Optics,
    # "Machine-vision lenses": "< 0.1 % (metrology)"); estimate for the general factory-automation lens
    # of such a fixture: -0.3 % (barrel) at the sensor's corner, 1596 px from the centre at fx 8000 px:
    # k1 = -0.003 / 0.1995^2.
    distortion: [-0.075, 0.0, 0.0, 0.0, 0.0]
    # estimate: stopped down to f/8 for depth of field (the leads stand millimetres above the board, and
    # the 25 degree view puts the board itself at ranging depths); the Airy core then spans ~2 px.
    f_number: 8.0
    pixel_pitch_um: 3.45           # Sony IMX264 (Basler acA2440-35uc data sheet)
    shadows: true                  # the key lamp casts the parts', leads' and gripper's shadows
    board_print: true              # a mottled solder mask and every footprint's silkscreen outline
    # estimate: legend-to-copper registration +-0.15 mm (a silkscreen is printed, not imaged with the copper)
    silkscreen_registration_std_mm: 0.05
