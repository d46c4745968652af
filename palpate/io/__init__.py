"""File formats: what palpate reads from and writes for the user."""
