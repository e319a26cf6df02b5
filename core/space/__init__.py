"""The control space: the log-relative PC space, its basis, the hull of real materials, building and loading spaces."""
