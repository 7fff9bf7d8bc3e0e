"""A line of cells: a Ray cluster as the executor of training and evaluation, MLflow as tracker and
registry (the `fleet` extra; nothing here is imported unless a cell config asks for it)."""
