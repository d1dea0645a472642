"""``forestdata inspect``: what a bag holds and which profile roles its topics fill."""

from __future__ import annotations

from forestdata.conversion.bag import BagSet, MissingTopicError, Trajectory
from forestdata.conversion.profile import Profile


def inspect_bag(traj: Trajectory, profile: Profile, assume_serialization: str | None = None) -> str:
    """A text table: topic, type, count, rate (Hz), span (s), role; then the role matching."""
    with BagSet(traj.paths, assume_serialization) as bag:
        topics = bag.topic_spans()
        try:
            roles, notes = bag.resolve_roles(profile)
            problem = ""
        except MissingTopicError as e:
            roles, notes, problem = e.roles, e.notes, str(e)
        role_of = {t: r for r, t in roles.items()}
        lines = [
            f"trajectory {traj.name}: {', '.join(str(p) for p in traj.paths)}",
            f"time span {bag.start_time:.3f} .. {bag.end_time:.3f} s "
            f"({bag.end_time - bag.start_time:.2f} s), profile '{profile.name}'",
            f"{'topic':40s} {'type':36s} {'count':>7s} {'rate Hz':>8s} {'span s':>8s}  role",
        ]
        for t in topics:
            lines.append(
                f"{t.topic:40s} {t.msgtype:36s} {t.count:7d} {t.rate:8.2f} "
                f"{t.end - t.start:8.2f}  {role_of.get(t.topic, '-')}"
            )
        lines.append("roles:")
        for role in profile.topics:
            lines.append(f"  {role:15s} {roles.get(role, '-'):40s} {notes.get(role, '')}")
        if problem:
            lines.append("PROBLEM: " + problem)
    return "\n".join(lines)
