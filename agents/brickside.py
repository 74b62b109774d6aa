"""The exact set of modules an agent on the EV3 brick imports (Python 3.5.3).

``make test`` runs ``vermin --target=3.5-`` on these files, a test walks their
imports (standard library, msgpack and each other only), and the agent bundle of a
later issue is built from this list.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import os

BRICK_MODULES = (
    "protocol/__init__.py",
    "protocol/errors.py",
    "protocol/defaults.py",
    "protocol/mathutil.py",
    "protocol/messages.py",
    "protocol/codec.py",
    "protocol/keys.py",
    "protocol/faults.py",
    "protocol/ev3.py",
    "protocol/config.py",
    "protocol/link.py",
    "protocol/faulty_link.py",
    "protocol/inproc.py",
    "protocol/periodic.py",
    "protocol/rejects.py",
    "protocol/udp_frames.py",
    "protocol/udp_link.py",
    "agents/__init__.py",
    "agents/brickside.py",
    "agents/config.py",
    "agents/drive.py",
    "agents/backlash.py",
    "agents/pid.py",
    "agents/odometry.py",
    "agents/watchdog.py",
    "agents/hardware.py",
    "agents/core.py",
    "agents/runtime.py",
    "agents/main.py",
    "agents/backends/__init__.py",
    "agents/backends/ideal.py",
    "agents/backends/ev3dev.py",
)


def repo_root():
    """The folder that holds ``protocol/`` and ``agents/``."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


if __name__ == "__main__":
    print(" ".join(BRICK_MODULES))
