"""Stage 4, the application: the CLI, the stages as functions of files, recordings, figures, tables."""
