"""ROS_DOMAIN_IDs that no other run on this machine uses at the same time.

Two runs in one domain hear each other (a test's planner answering another test's simulator). Each id is
claimed by holding an exclusive ``flock`` on ``<lock folder>/implant-ros-domain-<id>.lock`` for as long as the
process lives (the kernel drops it when the process ends, however it ends), so concurrent test sessions,
benchmarks and launchers never share one.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections import deque
from pathlib import Path

VALID_IDS = range(1, 102)  # 0 is left to users; 102-232 would need other DDS port settings
_held: deque[tuple[int, int]] = deque()  # (domain id, file descriptor), oldest first


def _lock_folder() -> Path:
    folder = Path(os.environ.get("IMPLANT_DOMAIN_LOCKS", tempfile.gettempdir()))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def reserve_domain_id() -> int:
    """A domain id no other process holds; this process holds it until it exits.

    When every id is held and some by this process, its oldest one is handed out again (a test session goes
    through more contexts than there are ids; the oldest belongs to a test that is over).

    :raises RuntimeError: when other processes hold every id.
    """
    start = os.getpid() % len(VALID_IDS)
    held = {domain for domain, _ in _held}
    for i in range(len(VALID_IDS)):
        domain = VALID_IDS[(start + i) % len(VALID_IDS)]
        if domain in held:
            continue
        fd = os.open(_lock_folder() / f"implant-ros-domain-{domain}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held.append((domain, fd))
        return domain
    if _held:
        domain, fd = _held.popleft()
        _held.append((domain, fd))
        return domain
    raise RuntimeError("every ROS_DOMAIN_ID 1..101 is held by another process on this machine")
