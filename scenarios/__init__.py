"""The shipped scenario suites, as package data: paper/ (the paper's experiments), extra/ (more)."""
