"""What is computed from trained controllers and the model: the paper's experiments and figures,
the open-loop optimal reference and the benchmarks."""
