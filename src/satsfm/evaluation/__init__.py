"""Evaluation against reference metadata: the WRIVA-CVGL challenge metric and the paper's tables."""
