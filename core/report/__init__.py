"""Reports: the paper's figures from the data, and the headless PCA demo."""
