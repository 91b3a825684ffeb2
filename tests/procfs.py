"""What ``/proc`` says about processes and sockets, for tests that watch Ray's processes: the
process tree below a pid and the TCP addresses its processes listen on."""

from __future__ import annotations

import os
from pathlib import Path

LOOPBACK = {
    "0100007F",  # 127.0.0.1 (/proc/net/tcp, little-endian hex)
    "0000000000000000FFFF00000100007F",  # ::ffff:127.0.0.1
    "00000000000000000000000001000000",  # ::1
}


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (from ``/proc/*/stat``)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def listening(pids: set[int]) -> set[tuple[str, int]]:
    """(local address in /proc hex, port) of the TCP sockets ``pids`` hold in LISTEN."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                addr, port = cols[1].split(":")
                out.add((addr, int(port, 16)))
    return out
