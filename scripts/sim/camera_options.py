"""The camera command-line options that sim_cell.py, record_demos.py and evaluate.py share:
``--cameras``, ``--camera-frame``, ``--calib-error-m``, ``--calib-error-deg``, ``--calib-seed``."""
from __future__ import annotations

import argparse

from .frames import CAMERA_FRAMES, CalibrationError, check_camera_options


def add_camera_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--cameras", default="front",
                    help="comma list of front,left (base_link frame: merged into one organized cloud on /points; "
                         "optical: one cloud per camera)")
    ap.add_argument("--camera-frame", default="base_link", choices=CAMERA_FRAMES,
                    help="base_link: clouds already in base_link (default); optical: each camera's cloud in "
                         "<name>_camera_color_optical_frame plus the camera frames on /tf_static")
    ap.add_argument("--calib-error-m", type=float, default=0.0, metavar="M",
                    help="optical frame: published base_link->camera_link translation error, metres (exact)")
    ap.add_argument("--calib-error-deg", type=float, default=0.0, metavar="D",
                    help="optical frame: published base_link->camera_link rotation error, degrees (exact)")
    ap.add_argument("--calib-seed", type=int, default=None,
                    help="seed of the calibration error's directions (default: --seed)")


def camera_options(ap: argparse.ArgumentParser, a: argparse.Namespace) -> dict:
    """Validated options: {cameras: [CameraSpec], camera_frame, calibration: CalibrationError}.
    Bad values end the program through ``ap.error`` with the reason."""
    from .cell import camera_specs

    try:
        cameras = camera_specs([n.strip() for n in a.cameras.split(",")], a.width, a.height)
        calibration = CalibrationError(a.calib_error_m, a.calib_error_deg,
                                       a.seed if a.calib_seed is None else a.calib_seed)
        check_camera_options(a.camera_frame, calibration)
    except ValueError as e:
        ap.error(f"camera options: {e}")
    return {"cameras": cameras, "camera_frame": a.camera_frame, "calibration": calibration}
