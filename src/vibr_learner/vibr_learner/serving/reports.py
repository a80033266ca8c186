"""What the policy node says, without ROS: the lines it logs at configure, the camera's pace
against the control period, and its diagnostics (level, message and values), from the state of
``server`` and ``latency``. The node publishes and logs them as they come."""

from __future__ import annotations

from typing import Mapping, Sequence

from vibr_learner.serving.camera_sets import LIVE, SILENT, STALLED, WAITING, ApproximateTimeJoiner, CameraReport
from vibr_learner.serving.latency import LatencySummary
from vibr_learner.serving.server import CommandOrder, ControlPacer, ObservationJoiner, PolicyServer

OK, WARN, ERROR = "ok", "warn", "error"  # diagnostic levels (diagnostic_msgs/DiagnosticStatus's OK, WARN, ERROR)


def serving_lines(path: str, server: PolicyServer, order: CommandOrder, topics: Sequence[str],
                  transport: str, cameras: ApproximateTimeJoiner | None = None) -> list[tuple[str, str]]:
    """The (level, line) pairs logged once a policy is configured: what is served from where and
    how often, and the actuators' order."""
    policy = server.policy
    meta = policy.metadata
    pacer = server.pacer
    pace = f"acting every {pacer.period_s * 1e3:g} ms on the newest frame" if pacer else "acting on every frame"
    lines = [("info", f"serving {path} (task {meta.get('task')}, image {policy.image_size}, "
                      f"frame stack {policy.frame_stack}) from {', '.join(topics)} ({transport}); "
                      f"{pace} (every step beside a simulator)")]
    if cameras is not None:
        lines.append(("info", f"{len(topics)} cameras: sets of frames stamped within "
                              f"{cameras.max_skew_ns / 1e6:g} ms of each other (equal stamps beside a simulator); "
                              f"a camera silent for {cameras.image_timeout_s:g} s leaves the set, down to "
                              f"{cameras.min_cameras} camera(s)"))
    if policy.actuator_names is None:
        lines.append(("info", "the policy file names no actuators (exported before policies recorded them): "
                              "list the controller's joints in the policy's action order"))
    elif order.index is not None:
        lines.append(("info", f"actuators in the policy's action order: {', '.join(policy.actuator_names)}; "
                              f"the command is reordered to the controller's joints {', '.join(order.joints)}"))
    else:
        lines.append(("info", f"actuators in the policy's action order (the command's): "
                              f"{', '.join(policy.actuator_names)}"))
    return lines


class PaceReport:
    """Says when the camera's frames come further apart than the control period, and when they
    keep up again: ``check`` gives a (level, line) pair at each change, else None."""

    def __init__(self) -> None:
        self.camera_slower = False

    def check(self, pacer: ControlPacer | None) -> tuple[str, str] | None:
        if pacer is None or pacer.camera_slower == self.camera_slower:
            return None
        self.camera_slower = pacer.camera_slower
        interval_ms, period_ms = (pacer.frame_interval_s or 0.0) * 1e3, pacer.period_s * 1e3
        if self.camera_slower:
            return WARN, (f"camera frames come every {interval_ms:.0f} ms, slower than the control period "
                          f"{period_ms:g} ms the policy was trained at: acting on every frame as it comes (its "
                          f"frame stack then holds frames {interval_ms:.0f} ms apart, not {period_ms:g} ms)")
        return "info", f"camera frames come every {interval_ms:.0f} ms again: acting every {period_ms:g} ms"


def pace_values(pacer: ControlPacer | None) -> dict[str, str]:
    """The pacer's diagnostic values: the period, frames not acted on, the camera's interval."""
    if pacer is None:
        return {"control_period_ms": "every frame"}
    interval = pacer.frame_interval_s
    return {"control_period_ms": f"{pacer.period_s * 1e3:g}", "frames_unused": str(pacer.skipped),
            "camera_interval_ms": f"{interval * 1e3:.1f}" if interval is not None else "unknown"}


def diagnostic_status(state: str, active: bool, silent: bool, new_failures: bool) -> tuple[str, str]:
    """The level (OK, WARN, ERROR) and message of the node's diagnostics: inactive, the camera
    silent (the safe action going out), the policy failing since the last report, or serving."""
    if not active:
        return OK, f"{state}: the policy is loaded, no commands until activated"
    if silent:
        return WARN, "no image within the timeout: publishing the safe action"
    if new_failures:
        return ERROR, "the policy produced non-finite actions or failed (safe action sent)"
    return OK, "serving"


def diagnostic_values(state: str, latency: LatencySummary, counts: Mapping[str, int], server: PolicyServer,
                      joiner: ObservationJoiner, topics: Sequence[str],
                      cameras: Sequence[CameraReport] | None = None) -> dict[str, str]:
    """The key-value pairs of the node's diagnostics, in their order."""
    return {
        "lifecycle_state": state,
        "latency_p50_ms": f"{latency.p50_ms:.3f}", "latency_p99_ms": f"{latency.p99_ms:.3f}",
        "latency_max_ms": f"{latency.max_ms:.3f}", "latency_samples": str(latency.count),
        **{name: str(count) for name, count in counts.items()},
        "nonfinite_outputs": str(server.nonfinite),
        "safe_actions_failed": str(server.failures),
        "frame_stack_restarts": str(server.restarts),
        "observations_dropped": str(joiner.dropped),
        **pace_values(server.pacer),
        "image_topics": ", ".join(topics),
        **(camera_values(cameras) if cameras is not None else {}),
    }


CAMERA_STATES = {LIVE: "sends frames: back in the set", SILENT: "sent no frame within the image timeout: out of "
                 "the set, the others go on", STALLED: "repeats its stamps (frames stopped advancing): out of the "
                 "set, the others go on", WAITING: "not heard from yet"}


def camera_changes(changes: Sequence[tuple[int, str, str]], cameras: ApproximateTimeJoiner,
                   topics: Sequence[str]) -> list[tuple[str, str]]:
    """The (level, line) of each camera's change of state: a warning when one leaves the set."""
    lines = []
    for view, old, new in changes:
        if old == WAITING and new == LIVE:
            continue  # a camera's first frame is no news
        live = cameras.states().count(LIVE)
        level = "info" if new == LIVE else WARN
        lines.append((level, f"camera {view} ({topics[view]}) {CAMERA_STATES[new]} ({live} of {len(topics)} live, "
                             f"at least {cameras.min_cameras} needed)"))
    return lines


def camera_values(cameras: Sequence[CameraReport]) -> dict[str, str]:
    """Each camera's state, rate and skew against the newest frame of its last set."""
    values = {}
    for r in cameras:
        values[f"camera{r.view}_state"] = r.state
        values[f"camera{r.view}_rate_hz"] = f"{r.rate_hz:.1f}" if r.rate_hz is not None else "unknown"
        values[f"camera{r.view}_skew_ms"] = f"{r.skew_ms:.1f}" if r.skew_ms is not None else "unknown"
    return values
