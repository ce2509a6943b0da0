"""The evaluation harness (``experiments.harness``), the standard task set
(``experiments.standard``) and the scripts that reproduce the paper's experiments."""
