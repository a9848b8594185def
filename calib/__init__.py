"""Camera–robot calibration: ChArUco board detection and hand-eye solving
(installed as clasp_perception.calib)."""

from clasp_perception.calib.charuco import CharucoBoard, detect_board_pose
from clasp_perception.calib.handeye import HandEyeResult, solve_hand_eye

__all__ = ["CharucoBoard", "HandEyeResult", "detect_board_pose", "solve_hand_eye"]
