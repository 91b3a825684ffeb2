"""What every check is given: the backend under check, its factory (for fresh backends) and
the run's options."""

from __future__ import annotations

from dataclasses import dataclass

from nesytamp.conformance.factory import BackendFactory, make_backend
from nesytamp.conformance.options import CheckOptions, Workspace
from nesytamp.conformance.result import CheckSkipped
from nesytamp.execution.backend import RobotBackend, TcpPose


@dataclass(frozen=True)
class CheckContext:
    """``backend``: the one the checks share, in whatever state the checks before left it;
    ``fresh()``: a new one from the factory (fault injection, determinism)."""

    backend: RobotBackend
    factory: BackendFactory
    options: CheckOptions

    def fresh(self) -> RobotBackend:
        return make_backend(self.factory)

    def motion_start(self, backend: RobotBackend | None = None) -> Workspace:
        """The workspace, once it is safe to move ``backend`` (default: the shared one): motion
        allowed and its TCP inside the workspace (a straight move between two points of the
        box stays in the box). ``CheckSkipped`` saying why not."""
        opts = self.options
        if not opts.allow_motion or opts.workspace is None:
            raise CheckSkipped("dry run: motion checks need --allow-motion and --workspace")
        pose = (backend or self.backend).tcp_pose()
        if not (isinstance(pose, TcpPose) and opts.workspace.contains(pose)):
            raise CheckSkipped(
                f"the TCP at {_where(pose)} lies outside --workspace {opts.workspace}: the "
                "checker moves only from inside it"
            )
        return opts.workspace


def _where(pose: object) -> str:
    if isinstance(pose, TcpPose):
        return f"({pose.x:.4g}, {pose.y:.4g}, {pose.z:.4g})"
    return repr(pose)


def pose_text(pose: TcpPose) -> str:
    """A pose as ``(x, y, z) m, yaw rad`` for a message."""
    return f"({pose.x:.4f}, {pose.y:.4f}, {pose.z:.4f}) m, yaw {pose.yaw:.3f} rad"
