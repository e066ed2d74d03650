"""Cross-view localization of ground images against satellite rasters."""
