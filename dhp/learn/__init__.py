"""Stage 2, learning: the TSK controller and critic, the costs' gradients, DHP and the tuning run."""
