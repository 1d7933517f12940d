"""Inputs and outputs, no JAX: errors, atomic writes, TOML validation, units, image IO, the photo
packet (``../shared/spec/photo-packet.md``) and the material preset (``../shared/spec/material-preset.md``)."""
