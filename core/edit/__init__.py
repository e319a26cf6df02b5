"""Editing: the edit state, presets, gamut guidance, similarity, analytic spaces, starting from a Principled
material."""
