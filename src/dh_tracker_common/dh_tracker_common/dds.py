"""Loopback-only DDS by default: the Fast DDS profile next to this module.

:func:`use_loopback_profile` points Fast DDS at ``fastdds_loopback.xml`` (shared memory plus
UDPv4 on 127.0.0.1 only, discovery by initial peers on 127.0.0.1, no multicast) and sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` so that rmw_fastrtps keeps the profile's
discovery settings (with ``LOCALHOST`` it adds a UDP transport on every interface and
advertises the host's address). It does so only when the discovery range is unset or
``LOCALHOST``, the RMW is Fast DDS, and neither ``FASTRTPS_DEFAULT_PROFILES_FILE`` nor
``FASTDDS_DEFAULT_PROFILES_FILE`` is set: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (or your
own profile file) opts out. env.sh does the same for the shell; every node's runner and the
``graph`` command call it before rclpy.init, so processes started without env.sh (``ros2
run``, ``ros2 launch``) are loopback-only as well.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["PROFILE", "PROFILE_VARS", "use_loopback_profile"]

#: the loopback profile (installed with the package)
PROFILE = Path(__file__).with_name("fastdds_loopback.xml")
#: Fast DDS 2.x reads the first, 3.x the second
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def use_loopback_profile(environ: MutableMapping[str, str] | None = None) -> bool:
    """Apply the loopback profile to ``environ`` (default ``os.environ``) unless the user
    chose otherwise (see the module docstring); True when it is in effect.

    A profile file of the user's own is left alone; with a discovery range other than
    LOCALHOST (SUBNET: the opt-out) this profile is taken off again if env.sh had set it.
    """
    env = os.environ if environ is None else environ
    set_ = [env[v] for v in PROFILE_VARS if env.get(v)]
    if any(Path(p).name != PROFILE.name for p in set_):
        return False                                    # the user's own profile
    # env.sh names the source tree's copy, this module the installed one: either is ours
    mine = set_[0] if set_ else str(PROFILE)
    applied = bool(set_)
    fast = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp").startswith("rmw_fastrtps")
    wanted = env.get(_RANGE, "") in ("", "LOCALHOST") or (
        applied and env.get(_RANGE) == "SYSTEM_DEFAULT")
    if fast and wanted and PROFILE.is_file():
        for var in PROFILE_VARS:
            env[var] = mine
        env[_RANGE] = "SYSTEM_DEFAULT"
        return True
    for var in PROFILE_VARS:                            # opted out: SUBNET, OFF, ...
        if env.get(var):
            del env[var]
    return False
