"""Camera intrinsics of one Cozmo from views of a printed ChArUco board (``pcm calibrate``).

The localiser's poses are only as good as fx, fy, cx, cy and the distortion: a focal length
5 % off is a range 5 % off.  The nominal values (about 58 degrees horizontal at 320x240,
``CameraModel()``) stay the default when there is no calibration file.

Why a ChArUco board: its corners are chessboard corners (sub-pixel accurate, unlike marker
corners) and every corner is identified by the markers next to it, so a view that shows only
part of the board still counts; at 15 cm Cozmo sees about a third of an A4 page.

By concern: ``board`` (the board, its printable image, its corners in a frame), ``png`` (the
printed image's dpi), ``solve`` (the intrinsics from the frames), ``capture`` (frames from a
folder or a robot), ``camera_file`` (the TOML file), ``command`` (``pcm calibrate``'s arguments).
"""

from .board import DEFAULT_BOARD, CalibrationBoard, board_image, detect_board, save_board_image
from .camera_file import CalibrationFileError, camera_from_dict, load_camera, nominal_camera, save_calibration
from .capture import IMAGE_SUFFIXES, capture_frames, load_frames
from .command import add_parser, board_from_args, calibrate_from_frames, run, summary
from .png import INCH_M, with_png_dpi
from .solve import DEFAULT_FLAGS, MIN_CORNERS, MIN_VIEWS, CalibrationError, CalibrationResult, calibrate

__all__ = [
    "DEFAULT_BOARD", "DEFAULT_FLAGS", "IMAGE_SUFFIXES", "INCH_M", "MIN_CORNERS", "MIN_VIEWS", "CalibrationBoard",
    "CalibrationError", "CalibrationFileError", "CalibrationResult", "add_parser", "board_from_args", "board_image",
    "calibrate", "calibrate_from_frames", "camera_from_dict", "capture_frames", "detect_board", "load_camera",
    "load_frames", "nominal_camera", "run", "save_board_image", "save_calibration", "summary", "with_png_dpi",
]
