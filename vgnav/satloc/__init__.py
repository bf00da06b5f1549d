"""SatLoc: the three localisation layers of SatLoc-Fusion (Remote Sensing 2025, 17, 3048).

Layer 1 (absolute localisation against a satellite map), Layer 2 (homography visual
odometry), Layer 3 (optical-flow velocity), and the paper-faithful SatLoc KF baseline.
"""
