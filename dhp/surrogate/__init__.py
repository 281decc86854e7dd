"""Stage 1, the surrogate: the paper's single-track model with exact Jacobians, identified from MuJoCo."""
