"""The application layer: what a command does (survey, deploy, calibrate, sweep, texture,
estimate, ...), over the diagrams, the systems and palpate.io; the only code above it is
palpate/commands (docs/ARCHITECTURE.md)."""
