"""Evaluation of frozen representations: readouts, linear probes, baselines, metrics, reports.

The probe core works on plain arrays (features, labels, split indices) and knows nothing of
checkpoints; :mod:`evaluation.experiment` is where run folders and stores meet it.
"""
