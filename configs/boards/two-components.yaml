# The five-component board's first two parts alone (pin header, LED): a short job for soaks and
# quick looks. Paths are relative to this file. Units: mm, degrees.
name: two-components
description: pin header and LED
board:
  position_mm: [400.0, 0.0, 20.0]   # top surface centre of the PCB in the fixture
  yaw_deg: 0.0
  size_mm: [80.0, 60.0, 1.6]
components:
  - ../components/ph.yaml
  - ../components/led.yaml
boards: 20
on_component_failure: skip          # skip | stop_board | stop_job
