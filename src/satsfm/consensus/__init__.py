"""Consensus of a submodel with its images' cross-view hypotheses (KDE, PIPELINE section 5)."""
