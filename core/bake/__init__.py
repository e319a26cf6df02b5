"""Baking: a tabulated BRDF as lobes for a shader, and the lookup-texture file."""
