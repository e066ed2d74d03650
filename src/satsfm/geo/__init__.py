"""Geodesy and geometry: local ENU frames, UTM and meridian convergence, camera orientations, rasters."""
