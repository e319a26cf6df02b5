"""Rendering: the numpy reference renderer, HDRIs, image differences, validation against Cycles."""
