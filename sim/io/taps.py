"""Taps on a closed-loop run: a ROS log of it (``simulate --bag``) and its setpoints streamed
on a CAN bus (``simulate --can``).

:class:`TapSystem` is a Drake LeafSystem with a periodic publish event at the controller's
rate (it has no state: the sinks it calls are outside the diagram, like a file or a bus, and
keep their own bookkeeping of what they already sent). :func:`closed_loop_taps` returns the
hook that ``sim.closed_loop.diagram.build_closed_loop(taps=...)`` calls before building:
it adds the TapSystem and connects it to the laser, camera, odometry, perception and
controller ports.

Input ports: ``scan`` (LaserScan), ``estimated_state`` (11, in O), ``setpoints`` (5:
delta_ref, v_delta_ref, u_ref, plan_id, phase), ``status`` (ControllerState, evaluated only
when the plan id changes), ``detections`` (PerceptionOutput) and, with the camera, ``image``.

The log (:class:`BagRecorder`): ``/scan`` sensor_msgs/LaserScan (frame ``laser``), ``/odom``
nav_msgs/Odometry (``odom`` -> ``base_link``, the odometry estimate, at 50 Hz), ``/tf`` and
``/tf_static`` (ROS 2 logs: odom -> base_link, base_link -> laser -> camera),
``/rlpf/setpoints`` rlpf_dock_msgs/Setpoints (its definition is in the log), ``/rlpf/plan``
nav_msgs/Path (each new plan, in ``odom``), ``/rlpf/detections``
geometry_msgs/PoseWithCovarianceStamped (the perception's detections in ``odom``) and, with the
camera, ``/camera/image_raw`` sensor_msgs/Image (rgb8). Stamps: simulated time (ns from 0).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, PSI, U, X, Y
from rlpf.laserscan import LaserScan
from sim.closed_loop.controller import PHASES, ControllerState
from sim.closed_loop.perception import PerceptionOutput


class TapSystem(LeafSystem):
    """Calls ``sink.tick(t, self, context)`` for each sink every ``period`` s (a publish
    event). The sinks read the inputs through :meth:`value`."""

    def __init__(self, sinks: list, period: float, scanner, camera: bool):
        super().__init__()
        self.set_name("taps")
        self.sinks = list(sinks)
        empty = LaserScan.from_spec(scanner, np.full(scanner.num_beams, np.inf))
        self.ports = {
            "scan": self.DeclareAbstractInputPort("scan", AbstractValue.Make(empty)),
            "estimated_state": self.DeclareVectorInputPort("estimated_state", NX),
            "setpoints": self.DeclareVectorInputPort("setpoints", 5),
            "status": self.DeclareAbstractInputPort("status",
                                                    AbstractValue.Make(ControllerState())),
            "detections": self.DeclareAbstractInputPort(
                "detections", AbstractValue.Make(PerceptionOutput())),
        }
        if camera:
            self.ports["image"] = self.DeclareAbstractInputPort("image", AbstractValue.Make({}))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def value(self, name: str, context):
        """The value on input port ``name`` (None for a port this tap does not have)."""
        port = self.ports.get(name)
        return None if port is None else port.Eval(context)

    def _publish(self, context) -> None:
        t = float(context.get_time())
        for s in self.sinks:
            s.tick(t, self, context)


def closed_loop_taps(sinks: list, period: float, scanner):
    """The ``taps`` hook of build_closed_loop: adds a TapSystem calling ``sinks``."""

    def hook(builder, systems: dict) -> None:
        cam = systems.get("camera")
        tap = builder.AddSystem(TapSystem(sinks, period, scanner, cam is not None))
        c = builder.Connect
        c(systems["laser"].GetOutputPort("scan"), tap.GetInputPort("scan"))
        c(systems["odometry"].GetOutputPort("estimated_state"),
          tap.GetInputPort("estimated_state"))
        c(systems["controller"].GetOutputPort("setpoints"), tap.GetInputPort("setpoints"))
        c(systems["controller"].GetOutputPort("status"), tap.GetInputPort("status"))
        c(systems["perception"].GetOutputPort("detections"), tap.GetInputPort("detections"))
        if cam is not None:
            c(cam.GetOutputPort("image"), tap.GetInputPort("image"))

    return hook


class CanSink:
    """Streams each tick's setpoints as one frame (sim.io.can.CanStreamer)."""

    def __init__(self, streamer):
        self.streamer = streamer

    def tick(self, t: float, tap: TapSystem, context) -> None:
        sp = tap.value("setpoints", context)
        self.streamer.send(t, float(sp[0]), float(sp[1]), float(sp[2]), int(round(sp[4])))


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _quat(T, yaw: float):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                             w=float(np.cos(yaw / 2)))


class BagRecorder:
    """Writes the run into an open :class:`sim.io.rosbag.LogWriter` (see the module doc)."""

    def __init__(self, writer, X_VL, X_LC=None):
        self.w, self.X_VL, self.X_LC = writer, X_VL, X_LC
        self.T = writer.store.types
        self.last = {"scan": -np.inf, "image": -np.inf, "det": -np.inf}
        self.plan_id = 0
        self.counts = {"scans": 0, "images": 0, "plans": 0, "detections": 0, "ticks": 0}
        self._static_done = False

    def tick(self, t: float, tap: TapSystem, context) -> None:
        from sim.io.rosbag import POSE_TYPE, SCAN_TYPE, image_to_msg, pose_msg, scan_to_msg

        w, ns = self.w, _ns(t)
        if not self._static_done:
            self._static(ns)
        scan = tap.value("scan", context)
        if scan.meta.get("valid", False) and scan.stamp > self.last["scan"]:
            self.last["scan"] = scan.stamp
            plain = LaserScan(scan.angle_min, scan.angle_increment, scan.range_min,
                              scan.range_max, scan.ranges, scan.intensities, scan.stamp,
                              "laser", scan.time_increment, scan.scan_time)
            w.write("/scan", SCAN_TYPE, _ns(scan.stamp), scan_to_msg(plain, w.store))
            self.counts["scans"] += 1
        img = tap.value("image", context)
        if img and img.get("stamp", -np.inf) > self.last["image"]:
            self.last["image"] = img["stamp"]
            w.write("/camera/image_raw", "sensor_msgs/msg/Image", _ns(img["stamp"]),
                    image_to_msg(img["image"], w.store, _ns(img["stamp"]), "camera"))
            self.counts["images"] += 1
        det: PerceptionOutput = tap.value("detections", context)
        if det.stamp > self.last["det"]:
            self.last["det"] = det.stamp
            for X_OP, cov, _pcp in det.detections:
                w.write("/rlpf/detections", POSE_TYPE, ns,
                        pose_msg(w.store, _ns(det.stamp), "odom", *X_OP, cov))
                self.counts["detections"] += 1
        z = tap.value("estimated_state", context)
        self._odom(ns, z)
        sp = tap.value("setpoints", context)
        self._setpoints(ns, sp)
        if int(round(sp[3])) != self.plan_id:
            self.plan_id = int(round(sp[3]))
            st: ControllerState = tap.value("status", context)
            if st.traj is not None:
                self._plan(ns, st.traj)
        self.counts["ticks"] += 1

    def _tf(self, parent: str, child: str, ns: int, xyz, q):
        T = self.T
        from sim.io.rosbag import header

        return T["geometry_msgs/msg/TransformStamped"](
            header=header(self.w.store, ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]),
                                                           z=float(xyz[2])),
                rotation=q))

    def _static(self, ns: int) -> None:
        self._static_done = True
        if self.w.ros1:  # tf2_msgs/TFMessage is not in the ROS 1 typestore
            return
        T = self.T
        tfs = [self._tf("base_link", "laser", ns, (self.X_VL.x, self.X_VL.y, 0.0),
                        _quat(T, self.X_VL.yaw))]
        if self.X_LC is not None:
            qd = self.X_LC.rotation().ToQuaternion()
            tfs.append(self._tf("laser", "camera", ns, self.X_LC.translation(),
                                T["geometry_msgs/msg/Quaternion"](x=qd.x(), y=qd.y(),
                                                                  z=qd.z(), w=qd.w())))
        self.w.write("/tf_static", "tf2_msgs/msg/TFMessage", ns,
                     T["tf2_msgs/msg/TFMessage"](transforms=tfs))

    def _odom(self, ns: int, z) -> None:
        from sim.io.rosbag import header

        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(z[X]), y=float(z[Y]), z=0.0),
            orientation=_quat(T, float(z[PSI])))
        V3 = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](linear=V3(x=float(z[U]), y=0.0, z=0.0),
                                             angular=V3(x=0.0, y=0.0, z=0.0))
        msg = T["nav_msgs/msg/Odometry"](
            header=header(self.w.store, ns, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                           covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                             covariance=np.zeros(36)))
        self.w.write("/odom", "nav_msgs/msg/Odometry", ns, msg)
        if not self.w.ros1:
            tf = self._tf("odom", "base_link", ns, (z[X], z[Y], 0.0), _quat(T, float(z[PSI])))
            self.w.write("/tf", "tf2_msgs/msg/TFMessage", ns,
                         T["tf2_msgs/msg/TFMessage"](transforms=[tf]))

    def _setpoints(self, ns: int, sp) -> None:
        from sim.io.rosbag import SETPOINTS_TYPE, header

        ph = int(round(sp[4]))
        msg = self.T[SETPOINTS_TYPE](
            header=header(self.w.store, ns, "base_link"), steer_angle=float(sp[0]),
            steer_rate=float(sp[1]), speed=float(sp[2]), plan_id=int(round(sp[3])),
            phase=ph, phase_name=str(PHASES[ph]) if 0 <= ph < len(PHASES) else "")
        self.w.write("/rlpf/setpoints", SETPOINTS_TYPE, ns, msg)

    def _plan(self, ns: int, traj, n: int = 60) -> None:
        from sim.io.rosbag import header

        T = self.T
        poses = []
        for tau in np.linspace(0.0, traj.T, n):
            zr, _ = traj.reference(tau)
            poses.append(T["geometry_msgs/msg/PoseStamped"](
                header=header(self.w.store, ns, "odom"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=float(zr[X]), y=float(zr[Y]),
                                                          z=0.0),
                    orientation=_quat(T, float(zr[PSI])))))
        self.w.write("/rlpf/plan", "nav_msgs/msg/Path", ns,
                     T["nav_msgs/msg/Path"](header=header(self.w.store, ns, "odom"),
                                            poses=poses))
        self.counts["plans"] += 1
