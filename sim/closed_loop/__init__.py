"""Closed-loop docking: a Drake Diagram of forklift, laser, camera, RLPF, pallet filter,
odometry and the receding-horizon docking controller, shown in Meshcat.

Modules (one job each):

* :mod:`.config` -- controller, odometry and run settings; the controller config YAML.
* :mod:`.plant` -- the true forklift plant (its own parameters) and parameter perturbation.
* :mod:`.laser` -- ``LaserSystem``: the 2D laser at its scan rate, mounted at ``X_VL``.
* :mod:`.camera` -- ``CameraSystem``: the optional camera at its frame rate.
* :mod:`.perception` -- ``PerceptionSystem``: RLPF on each scan, detections into frame O.
* :mod:`.pose_filter` -- ``PalletPoseFilter`` (Kalman + Mahalanobis gate) and its system.
* :mod:`.odometry` -- ``OdometrySystem``: drifting wheel/gyro odometry, the state estimate.
* :mod:`.planner` -- ``DockingPlanner``: the one adapter around ``docking.ocp.DockingOcp``.
* :mod:`.controller` -- ``DockingController``: re-planning, setpoint tracking, fallbacks.
* :mod:`.outcome` -- physical success check (forks in pockets, polygon contact, errors).
* :mod:`.visualizer` -- ``MeshcatVisualizer`` system and its HTML replay.
* :mod:`.scenario` -- docking scenarios: scene, start pose, rough initial pallet estimate.
* :mod:`.diagram` -- ``build_closed_loop`` / ``run_closed_loop``: wiring and the Simulator.
* :mod:`.export` -- the executed steer profile in docking/profile.py's CSV/JSON formats.
* :mod:`.faults` -- injected faults (laser, camera, solver, odometry, world) and their draws.

Frames: W world (sim.world), O odometry frame (coincides with W at the start; the controller
only knows O), V vehicle (rear-wheel centre, x towards the forks), L laser, P pallet (entry-face
centre, x into the pockets).
"""
