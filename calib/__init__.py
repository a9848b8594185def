"""Camera–robot calibration: ChArUco board detection and hand-eye solving
(installed as clasp_perception.calib)."""
