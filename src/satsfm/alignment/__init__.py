"""Alignment of levelled submodels to ENU with recursive splitting, and the geo-referenced outputs."""
