"""Real data in and setpoints out: ROS logs (``rosbag``), CAN frames (``can``), calibration
capture folders (``captures``) and the taps that record or stream a simulated run (``taps``).

Each module imports its third-party library (rosbags, cantools, python-can) only when used.
"""
