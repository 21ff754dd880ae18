"""Where is the robot: ArUco markers in one camera frame -> robot pose (x, y, theta) in the world.

Why it is built this way (numbers measured on rendered 320x240 frames, JPEG q50):

* All known markers in the frame are solved jointly.  One face-on 4 cm marker at
  30-50 cm constrains the camera's rotation badly (5-20 degrees off is common, the
  classic planar-target ambiguity); two markers 9 cm apart pin it to a fraction of a degree.
* The robot is on the floor and the head angle is known, so the camera's height, pitch and
  roll are not unknowns.  The final estimate is a 3-DOF (x, y, theta) least-squares fit of
  the corner reprojections, started from the free 6-DOF solvePnP solution(s).  This removes
  the pitch half of the planar ambiguity; the yaw half remains for a lone face-on marker
  and shows up as a flat direction of the fit, i.e. a large heading sigma.
* A lone marker gives two IPPE solutions; both are refined.  If the two floor-constrained
  minima explain the corners about equally well, the fix is ambiguous: its sigmas are
  widened to cover both.  A lone marker's fix is always labelled 'weak' (and its sigmas get
  an extra ``single_inflation``): even unambiguous, its heading is often degrees off at
  30-50 cm.  Beyond ``single_max_range_m`` a lone marker gives no fix at all.
* Far or tiny markers (beyond ``max_range_m`` or under ``min_side_px``) are not used: their
  corners are a few pixels apart and JPEG noise dominates.
* Uncertainty: sigma_px^2 (J^T J)^-1 of the 3-DOF fit (so it grows with range, with fewer
  or closer-together markers, and with the reprojection error), times ``inflation`` for
  what the linearisation does not see (corner bias of the detector, JPEG blocks, mounting
  error), with small floors.

Reprojection errors are RMS per image coordinate, in pixels.

Its parts: ``detection`` (the markers seen, and which are usable), ``floor_fit`` (starts and the
3-DOF fit), ``trust`` (sigmas, ambiguity, quality), ``localiser`` (the loop that drops outliers).
"""

from .detection import Detection, MarkerDetector
from .localiser import Fix, Localiser

__all__ = ["Detection", "Fix", "Localiser", "MarkerDetector"]
