"""Stage 3, evaluation: drive controllers in MuJoCo and on the surrogate, measure, compare, stress."""
