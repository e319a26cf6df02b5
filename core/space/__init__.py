"""The control space: the log-relative PC space, its basis, the hull of real materials, the inverse solve and the
sliders' scale it measures, building and loading spaces."""
