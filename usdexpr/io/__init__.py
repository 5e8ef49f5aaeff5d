"""File formats: USD stages, images, feature points. Everything that touches disk."""
