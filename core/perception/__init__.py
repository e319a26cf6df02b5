"""Perception: the attributes' vocabulary, survey ratings and their mean opinion scores, RBF functionals, the
attribute predictor."""
