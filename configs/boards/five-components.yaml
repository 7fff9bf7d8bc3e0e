# The paper's five components on one board, inserted in this order, board after board.
# Paths are relative to this file. Units: mm, degrees.
name: five-components
description: pin header, LED, small and large electrolytic capacitor, D-sub connector
board:
  position_mm: [400.0, 0.0, 20.0]   # top surface centre of the PCB in the fixture
  yaw_deg: 0.0
  size_mm: [80.0, 60.0, 1.6]
components:
  - ../components/ph.yaml
  - ../components/led.yaml
  - ../components/c1.yaml
  - ../components/dsub.yaml
  - ../components/c2.yaml
boards: 20
on_component_failure: skip          # skip | stop_board | stop_job
