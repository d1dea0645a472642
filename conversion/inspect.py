"""``forestdata inspect``: what a bag holds and which profile roles its topics fill; with
``--write-profile``, a starting profile for the bag (``scaffold``)."""

from __future__ import annotations

from pathlib import Path

from forestdata.conversion.bag import BagSet, MissingTopicError, Trajectory
from forestdata.conversion.profile import Profile, load_profile


def inspect_bag(
    traj: Trajectory,
    profile: Profile | None,
    assume_serialization: str | None = None,
    progress: bool = False,
    write_profile: Path | None = None,
    overwrite: bool = False,
) -> str:
    """A text table: topic, type, count, rate (Hz), span (s), role; then the role matching.

    ``progress``: a bar on stderr while the messages are read. ``write_profile``: first write
    a starting profile for this bag there (``scaffold.write_profile``; an existing file only
    with ``overwrite``), and match the roles with it instead of ``profile``."""
    with BagSet(traj.paths, assume_serialization) as bag:
        topics = bag.topic_spans(progress)
        if write_profile is not None:
            from forestdata.conversion.scaffold import write_profile as scaffold

            profile = load_profile(scaffold(bag, topics, write_profile, overwrite))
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
