"""Synthetic sites in the WRIVA-CVGL layout with exact ground truth (the demo's default and the test fixture).

Python API: ``synthesize_site(SynthConfig(scenario="campus", seed=0), "out/site")``; CLI: ``satsfm synth``.
"""
