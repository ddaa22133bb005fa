"""Evaluation: ``bclfilter bench`` (``runner``), its suites (``suites``: generated scenes,
OANet HDF5 files, folders of real images with cameras), the real-image suites (``images``),
the paper's metrics (``metrics``), the network-only evaluation (``evaluation``), generated
two-view scenes with exact ground truth (``synthetic``) and the speed benchmark (``speed``).

Nothing here is imported by the inference library.
"""
