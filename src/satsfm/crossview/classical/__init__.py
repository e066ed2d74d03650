"""The ``classical`` backend: training-free ground-to-satellite matching by masked NCC of a BEV.

Per image (crossview_methods.md sections 2d and 6.3; what was tried and measured: docs/experiments.md):

1. BEV: the image, undistorted, is warped onto the ground plane (inverse perspective mapping) with its
   camera, its height above the ground as its aligned SfM model measured it (``Query.camera_height_m``)
   or else the prior ``camera_height_m``, and the pitch and roll of SfM's gravity when
   known, else of the vertical vanishing point (``satsfm.crossview.vanishing``), else each of
   ``pitch_candidates_deg``; an image with no camera is tried with each of ``fov_search_hfov_deg``. It is
   masked to the cells inside the image, within ``near_m`` .. ``far_m`` and on pixels that look like
   ground (``bev.ground_mask``: colour and the texture's foreshortening; in the columns where SfM saw
   facades meet the ground, below them: ``satsfm.sfm.ground``). Two channels are correlated: a feature
   (the excess-green index, which keeps its contrast across the sun and colour change between photo and
   ortho, or gray levels) and its high-pass (less a Gaussian of ``highpass_sigma_m``: the texture, where
   the layout of lawns and paths repeats from block to block).
2. For each heading of a sweep, the BEV turned north-up is a template with the camera at its centre,
   and each channel is correlated with the satellite's over all translations by FFT (masked NCC,
   Padfield 2012): with the template normalised inside mask ``M`` (``sum M T = 0``), ``NCC(t) = (S * MT)(t)
   / sqrt(((S^2 * M)(t) - (S * M)(t)^2 / n) sum M T^2)``; the score is the channels' mean. Headings 90 deg
   apart share one template, correlated exactly with the satellite turned the other way.
3. Coarse retrieval: the sweep at ``coarse_resolution_m`` over every raster, each 70 m cell ranked by
   its best NCC; the top-K cells with distinct peaks go on.
4. Fine: in each retrieved cell at full resolution, the heading about the coarse one, then the pitch,
   then a finer heading step, and a parabola through the peak's neighbours for the sub-pixel position.
5. The ground map (``localize_all``): views with under ``ground_map_below_m2`` of ground in view (a
   facade close by: their strip of ground fits along many buildings) wait; the others teach the site's
   ground map at their top-1 poses (``satsfm.crossview.groundmap``); then each waiting view is matched
   with a third channel too, its free space (1 on its ground, 0 on the ``building_depth_m`` behind the
   facades that cut it off, ``bev.behind_facades``) against the map's ``P(ground)``.

Score: the peak NCC. Confidence of the top-1: how far it stands above the best peak elsewhere,
``(peak - runner_up) / peak``, clipped to [0, 1].

Rooms: ``config`` (the settings), ``ncc`` (the FFT masked NCC engine), ``features`` (what is correlated),
``satellite`` (the rasters' spectra, cached), ``view`` (an image prepared: undistorted, its ground and
BEVs, the cameras it is tried with), ``matcher`` (the sweep, the refinement and the ground map).
"""

from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.crossview.classical.matcher import NAME, ClassicalBackend

__all__ = ["NAME", "ClassicalBackend", "ClassicalConfig"]
