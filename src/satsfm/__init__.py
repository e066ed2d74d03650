"""satsfm: ground-to-satellite localization of unposed photo collections and geo-referenced SfM.

Importing the package is cheap: heavy dependencies (rasterio, pycolmap, torch) are imported by the
modules that need them, never here.
"""

__version__ = "0.1.0"
