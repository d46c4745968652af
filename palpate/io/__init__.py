"""User files and formats (contacts, recorded rows, recordings, IMU CSV, meshes, MCAP, the
replay): read and written here, over the base (palpate.errors, palpate.fileio); never imports
palpate.app (docs/ARCHITECTURE.md)."""
