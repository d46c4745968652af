"""Application layer: the code behind each command (builds runs, reads and writes files)."""
