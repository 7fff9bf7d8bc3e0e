"""py_trees leaves of the cell and the tree that strings them into one cell cycle."""
