"""Texture: train, classify and evaluate recordings, record slides, generated sets, the
simulated slide and its outputs (docs/texture.md)."""
