"""servocell: the cell application (CLI, configuration, backend protocol, geometry)."""
