"""The public upstream data: its layout below a data root (``layout.Upstream``), locating, verifying and
downloading it (``store``); the authors' published numbers (``published``)."""
