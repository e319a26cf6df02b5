"""The public upstream data: locating, verifying and downloading it; the authors' published numbers."""
