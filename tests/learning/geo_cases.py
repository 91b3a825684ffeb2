"""Hand-made traces with sensor-store entries for the geometric / improved rule tests.

The screw's axis is at ``AXIS`` (world x, y, m), head top at ``HEAD_Z``; the tool hovers
``HOVER`` above the head. Vision captures are stored as ``rgbd`` entries whose meta holds the
TCP at capture (as ``VisionCapture.to_arrays`` writes it), the successful Insert as an
``insert`` entry with its ``final_tcp`` (where the engaged socket ended).
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from nesytamp.domain import Domain
from nesytamp.execution.backend import TcpPose
from nesytamp.execution.records import TOUCH_SIDE, TOUCH_TOP, ForceProbe
from nesytamp.perception.store import SensorStore
from nesytamp.trace import TaskStatus, Trace
from nesytamp.values import Modality, PoseEstimate

from .traces import TraceBuilder, pv, sym

AXIS = (0.100, 0.200)
HEAD_Z = 0.050
HOVER = 0.030
TOL = 0.001  # the M6 socket's capture tolerance (m)

_counter = itertools.count()


def rgbd(store: SensorStore, tcp: tuple[float, float, float, float]) -> str:
    """A stored vision capture taken at ``tcp`` (believed TCP, world)."""
    arrays = {"rgb": np.zeros((2, 2, 3), np.uint8), "depth": np.zeros((2, 2), np.float32)}
    return store.put("rgbd", arrays, {"tcp": list(tcp), "shot": next(_counter)})


def insert_record(store: SensorStore, final_tcp: tuple[float, float, float, float]) -> str:
    arrays = {"final_tcp": np.array(final_tcp, dtype=float)}
    return store.put("insert", arrays, {"shot": next(_counter)})


def top_touch_probe(
    store: SensorStore, center: tuple[float, float, float, float], top_z: float, contacted: bool
) -> str:
    """A stored force probe around ``center``: a top touch stopping at ``top_z`` (on contact, or
    at its target when ``contacted`` is False) and one side touch that made contact."""
    yaw = center[3]
    probe = ForceProbe(
        center=center,
        touch_kind=np.array([TOUCH_TOP, TOUCH_SIDE], np.int8),
        start=np.array([[center[0], center[1], top_z + 0.003, yaw],
                        [center[0] + 0.018, center[1], top_z - 0.002, yaw]]),
        direction=np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]),
        contact_tcp=np.array([[center[0], center[1], top_z, yaw],
                              [center[0] + 0.0125, center[1], top_z - 0.002, yaw]]),
        contact_wrench=np.zeros((2, 6)),
        contacted=np.array([contacted, True]),
    )  # fmt: skip
    return store.put_record(probe)


def with_tcp_after(trace: Trace, tcps: dict[int, tuple[float, float, float, float]]) -> Trace:
    """``trace`` with ``outcome.tcp_after`` set on the given (executed) steps."""
    steps = list(trace.steps)
    for i, t in tcps.items():
        steps[i] = replace(steps[i], outcome=replace(steps[i].outcome, tcp_after=TcpPose(*t)))
    return replace(trace, steps=tuple(steps))


def hover(pose: tuple[float, ...]) -> tuple[float, float, float, float]:
    return (pose[0], pose[1], pose[2] + HOVER, pose[3])


def worked_case(
    domain: Domain,
    store: SensorStore | None,
    *,
    vision_xy: tuple[float, float] = (0.1030, 0.2010),
    force_xy: tuple[float, float] = (0.1002, 0.2001),
    aim_p: float = 0.9,
    above_p: float = 0.55,
    engaged_tcp: tuple[float, float, float, float] | None = (0.1000, 0.2000, 0.046, 0.2),
    store_captures: bool = True,
    task_id: str = "g0",
    force_z: float = HEAD_Z,
    force_ref: str = "ft/est",
) -> tuple[Trace, dict[str, str]]:
    """Move, Mate_vision (biased), Insert fails → Mate_force, Insert engages, Disassemble.

    Returns the trace and the refs by role: ``insert1`` (the failed Insert's vision captures:
    target_aim and above_screw), ``mate_force`` (the Mate_force step's captures), ``vision``
    / ``force`` (the pose estimates' inputs), ``engaged`` (the successful Insert's record).
    With ``store=None`` (or ``store_captures=False``) captures get refs not in any store.
    ``force_z`` / ``force_ref``: the force estimate's height and input ref (its probe).
    """
    use = store is not None and store_captures
    coarse = PoseEstimate((0.104, 0.203, HEAD_Z, 0.0), Modality.SYMBOLIC)
    vision = PoseEstimate((*vision_xy, HEAD_Z, 0.1), Modality.VISION, "vision_pose@0", "vis/est")
    force = PoseEstimate((*force_xy, force_z, 0.1), Modality.FORCE, "force_pose@0", force_ref)
    at_vision = hover(vision.pose)
    resting = (vision.pose[0], vision.pose[1], HEAD_Z + 0.0005, 0.0)  # on the head after a miss
    at_force = hover(force.pose)

    def cap(tcp: tuple[float, float, float, float], name: str) -> str:
        return rgbd(store, tcp) if use else f"rgbd/{name}"

    refs = {
        "insert1_aim": cap(at_vision, "i1a"),
        "insert1_above": cap(at_vision, "i1b"),
        "mf_aim": cap(resting, "mfa"),
        "mf_above": cap(resting, "mfb"),
        "insert2_aim": cap(at_force, "i2a"),
        "insert2_above": cap(at_force, "i2b"),
        "vision": vision.input_ref,
        "force": force.input_ref,
    }
    engaged_ref = (
        insert_record(store, engaged_tcp)
        if store is not None and engaged_tcp is not None
        else "ft/insert/4"
    )
    refs["engaged"] = engaged_ref
    b = TraceBuilder(domain, task_id)
    b.plan("Move", "Mate_vision", "Insert", "Disassemble")
    b.step(
        "Move",
        {"have_coarse_pose": sym("have_coarse_pose", True), "near_screw": sym("near_screw", False)},
        pose=coarse,
    )
    b.step(
        "Mate_vision",
        {
            "pattern": sym("pattern", False),
            "near_screw": sym("near_screw", True),
            "target_aim": pv("target_aim", 0.08, cap(hover(coarse.pose), "mv")),
        },
        pose=vision,
    )
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", aim_p, refs["insert1_aim"]),
            "above_screw": pv("above_screw", above_p, refs["insert1_above"]),
        },
        pose=vision,
        effect={"socketed": pv("socketed", 0.1, "ft/insert/2")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step(
        "Mate_force",
        {
            "pattern": sym("pattern", True),
            "near_screw": sym("near_screw", True),
            "above_screw": pv("above_screw", 0.2, refs["mf_above"]),
            "target_aim": pv("target_aim", 0.3, refs["mf_aim"]),
        },
        pose=force,
    )
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", 0.95, refs["insert2_aim"]),
            "above_screw": pv("above_screw", 0.97, refs["insert2_above"]),
        },
        pose=force,
        effect={"socketed": pv("socketed", 0.97, engaged_ref)},
    )
    b.step(
        "Disassemble",
        {
            "socketed": pv("socketed", 0.97, engaged_ref),
            "disassembled": pv("disassembled", 0.05, engaged_ref),
        },
        effect={"disassembled": pv("disassembled", 0.99, "ft/dis/6")},
    )
    trace = b.build(TaskStatus.SUCCESS, force)
    # Where each executed step left the tool (the trace's own record of the TCP).
    trace = with_tcp_after(
        trace,
        {
            0: hover(coarse.pose),
            1: at_vision,
            2: resting,
            3: at_force,
            4: (0.1000, 0.2000, 0.046, 0.2),
            5: (0.1000, 0.2000, 0.052, 0.2),
        },
    )
    return trace, refs
