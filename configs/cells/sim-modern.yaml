# The simulated fixture of sim.yaml on a modern cell (configs/cells/profiles/modern.yaml).
extends: [sim.yaml, profiles/modern.yaml]
name: sim-fixture-modern
