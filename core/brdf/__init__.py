"""BRDFs: the MERL grid, MERL files, neural and analytic models, colour, the analytic library."""
