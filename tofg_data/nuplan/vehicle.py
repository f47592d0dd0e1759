"""The nuPlan ego vehicle (a Chrysler Pacifica), as the devkit's vehicle_parameters.py gives it.

``ego_pose`` stores the rear axle; the box centre lies REAR_AXLE_TO_CENTER_M ahead of it
(front length 4.049 - rear length 1.127, halved and measured from the rear axle).
"""

EGO_LENGTH_M = 5.176
EGO_WIDTH_M = 2.297
EGO_HEIGHT_M = 1.777
EGO_REAR_AXLE_TO_CENTER_M = 1.461
EGO_WHEEL_BASE_M = 3.089  # rear axle to front axle: the kinematic bicycle model's length
