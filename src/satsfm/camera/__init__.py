"""Camera intrinsics at inference: EXIF priors, a user's calibration file, and which one each image gets.

Nothing here reads a site's ``reference/``: a real test site withholds it, so inference takes its
cameras from what the photos themselves carry (EXIF), from what the user states (``--calibration``), and
later from SfM's self-calibration (``satsfm.sfm``).
"""
