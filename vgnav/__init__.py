"""vgnav: factor-graph estimation for GNSS-denied UAV navigation.

Frames: world = ENU (metres) about a geodetic origin, body = FLU, camera = OpenCV.
Time: int64 nanoseconds in files, float seconds inside the estimator.
Quaternions are wxyz inside vgnav unless a name says ``xyzw``.
"""

__version__ = "0.1.0"
